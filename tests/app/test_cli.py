"""End-to-end runs of `python -m esrl` (the Hydra app) on small settings."""
import json

import numpy as np
import pytest

from esrl.io.mcap_log import read_trajectories

from conftest import FAST, run_esrl


#: a small ESRL run on the pendulum (trajectory optimisation, SNGP, two evaluation states with
#: optimality), for the tests of the stage cache
ESRL_SMALL = ["learner=trajopt", "regressor=sngp", "fitter=horizon", "deriver=baseline",
              "env/reward=pendulum_ch5", "setup=pendulum", "learner.n_train_samples=40",
              "learner.n_train_trajectories=2", "learner.n_test_samples=20", "learner.n_test_trajectories=1",
              "regressor.generations=10", "regressor.population_size=60", "regressor.threads=1",
              "eval.n_initial_states=2", "eval.optimality=true", "deriver.actions=[[-2.0,0.0,2.0]]"]


def _metrics(path):
    return json.loads((path / "metrics.json").read_text())


def test_single_run_writes_every_result_file(esrl_cli):
    res = esrl_cli(*FAST)
    assert res.returncode == 0, res.stderr
    assert "esrl results" in res.stdout
    run = esrl_cli.tmp / "run"
    m = _metrics(run)
    assert m["status"] == "ok" and m["env"] == "pendulum" and m["deriver"] == "baseline"
    assert m["aggregate"]["n_trajectories"] == 4
    trajs = read_trajectories(run / "trajectories.mcap")
    assert len(trajs) == 4
    # the logged returns are the returns in metrics.json
    np.testing.assert_allclose([t.rewards.sum() for t in trajs], m["per_trajectory"]["return"], rtol=1e-12)
    assert all(len(t.rewards) == 50 for t in trajs)  # t_sim 0.5 s / dt 0.01 s
    assert (run / "fuzzy_v.npz").exists()
    assert (run / ".hydra" / "config.yaml").exists()
    assert (run / "esrl.log").exists()


def test_same_seed_same_result(esrl_cli, tmp_path):
    a = esrl_cli(*FAST, "seed=3", "hydra.run.dir=" + str(tmp_path / "a"))
    b = esrl_cli(*FAST, "seed=3", "hydra.run.dir=" + str(tmp_path / "b"))
    assert a.returncode == 0 and b.returncode == 0, a.stderr + b.stderr
    ma, mb = _metrics(tmp_path / "a"), _metrics(tmp_path / "b")
    for key in ("return", "final_distance", "success"):
        assert ma["per_trajectory"][key] == mb["per_trajectory"][key]
    ta = read_trajectories(tmp_path / "a" / "trajectories.mcap")
    tb = read_trajectories(tmp_path / "b" / "trajectories.mcap")
    for x, y in zip(ta, tb):
        np.testing.assert_array_equal(x.states, y.states)
        np.testing.assert_array_equal(x.actions, y.actions)


BAD = [
    (["env=pendulm"], ["Could not find 'env/pendulm'", "pendulum", "double_pendulum", "magman", "drone"]),
    (["deriver=gird"], ["Could not find 'deriver/gird'", "baseline", "grid"]),
    (["env.dt=-1"], ["dt = -1.0 is invalid", "> 0"]),
    (["learner.gamma=1.5"], ["gamma = 1.5 is invalid"]),
    (["env.nonsense=1"], ["nonsense"]),
    (["learner.counts=[21]"], ["counts", "21"]),
    (["eval.n_initial_states=many"], ["eval.n_initial_states", "many"]),
    (["eval.n_initial_states=0"], ["n_initial_states = 0 is invalid"]),
    (["env=magman", "env.n_coils=0"], ["n_coils = 0"]),
    (["deriver=grid", "deriver.grid_points=[1]"], ["grid_points[0] = 1 is invalid"]),
    (["learner.actions=[[-5,0,5]]"], ["-5", "action"]),
    (["eval.success_dims=[2]"], ["eval.success_dims = [2] is invalid for env=pendulum", "< 2"]),
    (["eval.success_dims=[-1]"], ["eval.success_dims = [-1] is invalid"]),
]


@pytest.mark.parametrize("args,expected", BAD, ids=[" ".join(a) for a, _ in BAD])
def test_bad_config_stops_before_any_work(esrl_cli, args, expected):
    res = esrl_cli(*FAST, *args)
    out = res.stdout + res.stderr
    assert res.returncode != 0
    for text in expected:
        assert text in out, out
    assert "learning V" not in out  # refused before the learner started
    assert not (esrl_cli.tmp / "run" / "metrics.json").exists()


def test_help_lists_plugins(esrl_cli):
    res = esrl_cli("--help")
    assert res.returncode == 0
    for name in ("pendulum", "double_pendulum", "magman", "drone", "fuzzy_vi", "baseline", "grid"):
        assert name in res.stdout


def test_multirun_basic_launcher(esrl_cli):
    res = esrl_cli("-m", *FAST, "seed=0,1", "deriver=baseline,grid")
    assert res.returncode == 0, res.stderr
    jobs = sorted((esrl_cli.tmp / "multi").glob("*/metrics.json"))
    assert len(jobs) == 4
    derivers = sorted(json.loads(p.read_text())["deriver"] for p in jobs)
    assert derivers == ["baseline", "baseline", "grid", "grid"]


def test_multirun_joblib_launcher_matches_basic(esrl_cli, tmp_path):
    res = esrl_cli("-m", *FAST, "hydra/launcher=joblib", "hydra.launcher.n_jobs=2", "seed=0,1",
                   "deriver=grid", "hydra.sweep.dir=" + str(tmp_path / "joblib"))
    assert res.returncode == 0, res.stderr
    jobs = sorted((tmp_path / "joblib").glob("*/metrics.json"))
    assert len(jobs) == 2
    # each job is seeded only from its own config: a single run with seed=1 gives the same numbers
    single = esrl_cli(*FAST, "seed=1", "deriver=grid", "hydra.run.dir=" + str(tmp_path / "single"))
    assert single.returncode == 0
    by_seed = {json.loads(p.read_text())["seed"]: json.loads(p.read_text()) for p in jobs}
    assert by_seed[1]["per_trajectory"]["return"] == _metrics(tmp_path / "single")["per_trajectory"]["return"]


def test_invalid_job_in_sweep_is_recorded_and_others_run(esrl_cli):
    # grid on 5 coils (11^5 actions > max_actions) is refused, as in Table 2.2; baseline still runs
    res = esrl_cli("-m", "eval.n_initial_states=2", "eval.t_sim=0.2", "env=magman", "env.n_coils=5",
                   "learner.counts=[7,7]", "learner.actions=[[0,0.6]]", "deriver.grid_points=[11]",
                   "deriver=baseline,grid")
    statuses = sorted(json.loads(p.read_text())["status"] for p in (esrl_cli.tmp / "multi").glob("*/metrics.json"))
    assert res.returncode == 0, res.stderr
    assert statuses == ["invalid", "ok"]


def test_sweep_index_written(esrl_cli):
    res = esrl_cli("-m", *FAST, "seed=0,1")
    assert res.returncode == 0, res.stderr
    rows = json.loads((esrl_cli.tmp / "multi" / "sweep_index.json").read_text())
    assert [r["job"] for r in rows] == ["0", "1"]
    assert [r["overrides"].split()[-1] for r in rows] == ["seed=0", "seed=1"]
    for r in rows:
        m = _metrics(esrl_cli.tmp / "multi" / r["job"])
        assert r["mean_return"] == m["aggregate"]["mean_return"]
    assert "| job |" in (esrl_cli.tmp / "multi" / "sweep_index.md").read_text()


def test_resume_continues_an_interrupted_sweep(esrl_cli):
    import os
    import signal
    import subprocess
    import sys
    import time


    multi = esrl_cli.tmp / "multi"
    from classic_cli import classic

    args = [sys.executable, "-m", "esrl", *classic(["-m", f"hydra.sweep.dir={multi}", "eval.n_initial_states=2",
            "eval.t_sim=4", "learner.counts=[11,11]", "seed=0,1,2,3", "resume=true"])]
    env = dict(os.environ, ESRL_PROGRESS_BAR="0")
    proc = subprocess.Popen(args, cwd=esrl_cli.tmp, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                            start_new_session=True)
    deadline = time.time() + 120
    while time.time() < deadline and not (multi / "1" / "metrics.json").exists():
        time.sleep(0.1)
    os.killpg(proc.pid, signal.SIGKILL)  # killed midway: jobs 0 and 1 done, the rest not
    proc.wait()
    done = {j: (multi / j / "metrics.json").stat().st_mtime_ns for j in "0123" if (multi / j / "metrics.json").exists()}
    assert "0" in done and "3" not in done
    res = subprocess.run(args, cwd=esrl_cli.tmp, env=env, capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stderr
    for j in "0123":
        assert (multi / j / "metrics.json").exists()
    for j, mtime in done.items():  # finished jobs were skipped, not recomputed
        assert (multi / j / "metrics.json").stat().st_mtime_ns == mtime
    assert res.stderr.count("skipped") + res.stdout.count("skipped") >= len(done)


def test_model_cache_shares_one_fit_between_jobs(esrl_cli, tmp_path):
    cache = tmp_path / "cache"
    sr = [*FAST, "regressor=fuzzy_bf", "regressor.counts=[7,7]", "fitter=mse", "sr_data.counts=[9,9]",
          f"output.model_cache_dir={cache}"]
    a = esrl_cli(*sr, "deriver=baseline", "hydra.run.dir=" + str(tmp_path / "a"))
    b = esrl_cli(*sr, "deriver=grid", "deriver.grid_points=[5]", "hydra.run.dir=" + str(tmp_path / "b"))
    fb = esrl_cli(*sr, "deriver=fuzzy_baseline", "hydra.run.dir=" + str(tmp_path / "fb"))
    plain = esrl_cli(*FAST, "hydra.run.dir=" + str(tmp_path / "plain"))
    assert a.returncode == b.returncode == fb.returncode == plain.returncode == 0, a.stderr + b.stderr + fb.stderr
    assert "reusing the cached fit" not in (tmp_path / "a" / "esrl.log").read_text()
    assert "reusing the cached fit" in (tmp_path / "b" / "esrl.log").read_text()
    # fuzzy_baseline uses only the learned fuzzy V: no regression, no cache, the plain fuzzy-V Baseline
    fb_log = (tmp_path / "fb" / "esrl.log").read_text()
    assert "regressor=fuzzy_bf is not run" in fb_log and "reusing the cached fit" not in fb_log
    assert _metrics(tmp_path / "fb")["regression"] is None
    assert _metrics(tmp_path / "fb")["per_trajectory"]["return"] == _metrics(tmp_path / "plain")["per_trajectory"]["return"]
    assert _metrics(tmp_path / "a")["per_trajectory"]["return"] != _metrics(tmp_path / "plain")["per_trajectory"]["return"]


def test_stage_cache_shares_the_data_set_and_the_reference_between_models(esrl_cli, tmp_path):
    """Tables 5.3/5.5/5.7: the models of one table share the trajectory-optimisation data set
    (learner_seed) and the optimality reference; a second model (another seed) loads both."""
    cache = tmp_path / "cache"
    esrl_small = [*ESRL_SMALL, "learner_seed=0", f"output.stage_cache_dir={cache}"]
    a = esrl_cli(*esrl_small, "seed=0", "hydra.run.dir=" + str(tmp_path / "a"))
    b = esrl_cli(*esrl_small, "seed=1", "hydra.run.dir=" + str(tmp_path / "b"))
    assert a.returncode == 0 and b.returncode == 0, a.stderr + b.stderr
    log_a, log_b = (tmp_path / "a" / "esrl.log").read_text(), (tmp_path / "b" / "esrl.log").read_text()
    assert "reusing the cached" not in log_a
    assert "reusing the cached data set" in log_b and "reusing the cached reference returns" in log_b
    ma, mb = _metrics(tmp_path / "a"), _metrics(tmp_path / "b")
    # the same data set: identical samples (the run dirs keep a copy each)
    za, zb = np.load(tmp_path / "a" / "dataset.npz"), np.load(tmp_path / "b" / "dataset.npz")
    np.testing.assert_array_equal(za["states"], zb["states"])
    # the same reference returns: O_t * R_t is R_t^o for both models
    ra = np.array(ma["per_trajectory"]["return"]) * np.array(ma["per_trajectory"]["optimality_percent"]) / 100
    rb = np.array(mb["per_trajectory"]["return"]) * np.array(mb["per_trajectory"]["optimality_percent"]) / 100
    np.testing.assert_allclose(ra, rb, rtol=1e-9)
    assert mb["timings"]["learn_s"] < ma["timings"]["learn_s"]
    # the samples do not depend on gamma: another gamma reuses them, and its fit uses its own gamma
    c = esrl_cli(*esrl_small, "seed=1", "learner.gamma=0.9", "hydra.run.dir=" + str(tmp_path / "c"))
    assert c.returncode == 0, c.stderr
    assert "reusing the cached data set" in (tmp_path / "c" / "esrl.log").read_text()
    zc = np.load(tmp_path / "c" / "dataset.npz")
    np.testing.assert_array_equal(za["states"], zc["states"])
    assert float(za["gamma"]) == 0.95 and float(zc["gamma"]) == 0.9


def test_ctrl_c_during_regression_keeps_the_data_and_the_best_model(esrl_cli):
    """Issue: an interrupted run keeps what it finished. Ctrl-C during the SNGP evolution stops it
    after the current generation, saves the best model so far, and ends the run."""
    import os
    import signal
    import subprocess
    import sys
    import time

    from classic_cli import classic

    run = esrl_cli.tmp / "run"
    args = [sys.executable, "-m", "esrl", *classic([f"hydra.run.dir={run}", *FAST, "regressor=sngp", "fitter=mse",
                                                     "regressor.version=v2", "regressor.generations=10000000",
                                                     "regressor.population_size=100", "regressor.log_interval_s=0.2"])]
    env = dict(os.environ, ESRL_PROGRESS_BAR="0")
    proc = subprocess.Popen(args, cwd=esrl_cli.tmp, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    log = run / "esrl.log"
    deadline = time.time() + 120
    while time.time() < deadline and not (log.exists() and "generation" in log.read_text()):
        time.sleep(0.1)
    assert (run / "fuzzy_v.npz").exists()  # the learned V was saved before the regression began
    assert not (run / "model.json").exists()
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode != 0  # the run stopped
    assert (run / "model.json").exists()  # with the best model so far
    text = log.read_text()
    assert "stopping after the current generation" in text and "best model so far" in text
    assert not (run / "metrics.json").exists()
    from esrl.models.serialization import load_symbolic_v

    assert np.all(np.isfinite(load_symbolic_v(run / "model.json").value(np.zeros((3, 2)))))


def test_parallel_jobs_compute_a_shared_stage_once(tmp_path):
    """The first two jobs of a sweep start together on an empty stage cache: one samples the data
    set and computes the references, the other waits for it and loads both (stage_lock)."""
    from concurrent.futures import ThreadPoolExecutor

    cache = tmp_path / "cache"
    small = [*ESRL_SMALL, "learner_seed=0", f"output.stage_cache_dir={cache}"]
    with ThreadPoolExecutor(2) as pool:
        jobs = [pool.submit(run_esrl, [*small, f"seed={s}", f"hydra.run.dir={tmp_path / str(s)}"], tmp_path)
                for s in (0, 1)]
        results = [j.result() for j in jobs]
    assert all(r.returncode == 0 for r in results), results[0].stderr + results[1].stderr
    logs = [(tmp_path / str(s) / "esrl.log").read_text() for s in (0, 1)]
    assert sum("reusing the cached data set" in t for t in logs) == 1
    assert sum("reusing the cached reference returns" in t for t in logs) == 1
    assert len(list(cache.glob("learn-*/index.json"))) == 1


def test_optimality_bound_reproduces_the_run_and_bounds_its_optimality(tmp_path):
    """benchmarks/optimality_bound.py: the run's closed loop and reference returns come out as the
    run's own, replaying the reference's actions on env.step gives R_t^o back, and the best return
    found is at least RSPD's and the reference's, so O_max >= O_t on every state."""
    import subprocess
    import sys
    from pathlib import Path

    run = tmp_path / "run"
    res = run_esrl([*ESRL_SMALL, "eval.n_initial_states=3", f"hydra.run.dir={run}"], tmp_path)
    assert res.returncode == 0, res.stderr
    script = Path(__file__).resolve().parents[2] / "benchmarks" / "optimality_bound.py"
    out = tmp_path / "bound.json"
    p = subprocess.run([sys.executable, str(script), str(run), "--out", str(out)], capture_output=True, text=True)
    assert p.returncode == 0, p.stderr
    b, m = json.loads(out.read_text()), _metrics(run)["per_trajectory"]
    np.testing.assert_allclose(b["reference_return"], m["reference_return"], rtol=1e-12)
    np.testing.assert_allclose(b["rspd_return"], m["return"], rtol=1e-12)
    np.testing.assert_allclose(b["optimality_percent"], m["optimality_percent"], rtol=1e-12)
    cand = {k: np.array(v, dtype=float) for k, v in b["candidate_returns"].items()}
    R_ref, R = np.array(b["reference_return"]), np.array(b["rspd_return"])
    # polishing never loses return (up to the open-loop rounding drift of the upright pendulum)
    assert np.all(cand["ref+polish"] >= R_ref - 1e-4 * np.abs(R_ref))
    assert np.all(cand["rspd+polish"] >= R - 1e-4 * np.abs(R))
    # the polished plans' returns, replayed independently on env.step
    for k, v in b["polished_replayed_on_env_step"].items():
        np.testing.assert_allclose(v, cand[k], rtol=1e-4)
    best = np.array(b["best_return"])
    assert np.all(best >= np.maximum(cand["ref"], cand["rspd"]))
    assert np.all(np.array(b["optimality_max_percent"]) >= np.array(b["optimality_percent"]) - 1e-9)
    assert "median O_max" in p.stdout


def test_precomputed_references_are_used_by_the_run(tmp_path):
    """benchmarks/precompute_references.py fills the stage cache with the run's R_t^o, and the run
    (same overrides) loads them instead of optimising again."""
    import subprocess
    import sys
    from pathlib import Path

    cache = tmp_path / "cache"
    small = [*ESRL_SMALL, f"output.stage_cache_dir={cache}"]
    script = Path(__file__).resolve().parents[2] / "benchmarks" / "precompute_references.py"
    pre = subprocess.run([sys.executable, str(script), *small], cwd=tmp_path, capture_output=True, text=True)
    assert pre.returncode == 0, pre.stderr
    assert "2/2 references ok" in pre.stdout
    assert len(list(cache.glob("reference-*/index.json"))) == 1
    res = run_esrl([*small, f"hydra.run.dir={tmp_path / 'run'}"], tmp_path)
    assert res.returncode == 0, res.stderr
    assert "reusing the cached reference returns" in (tmp_path / "run" / "esrl.log").read_text()
    # without a cache the script refuses: the work would be thrown away
    bare = [a for a in small if not a.startswith("output.stage_cache_dir")]
    pre = subprocess.run([sys.executable, str(script), *bare], cwd=tmp_path, capture_output=True, text=True)
    assert pre.returncode != 0 and "stage_cache_dir" in pre.stderr


def test_reevaluate_reproduces_a_run_and_applies_overrides(esrl_cli, tmp_path):
    """benchmarks/reevaluate.py: a saved run evaluated again with its own settings gives its numbers
    (same seed, same result, same reference returns); an override changes the evaluation only."""
    import subprocess
    import sys
    from pathlib import Path

    small = ["learner=trajopt", "regressor=sngp", "fitter=horizon", "deriver=baseline", "env/reward=pendulum_ch5",
             "setup=pendulum", "learner.n_train_samples=40", "learner.n_train_trajectories=2",
             "learner.n_test_samples=20", "learner.n_test_trajectories=1", "regressor.generations=10",
             "regressor.population_size=60", "regressor.threads=1", "eval.n_initial_states=3",
             "eval.optimality=true", "deriver.actions=[[-2.0,0.0,2.0]]"]
    run = tmp_path / "sweep" / "0"
    res = esrl_cli(*small, "hydra.run.dir=" + str(run))
    assert res.returncode == 0, res.stderr
    script = Path(__file__).resolve().parents[2] / "benchmarks" / "reevaluate.py"

    def reevaluate(out, *overrides):
        p = subprocess.run([sys.executable, str(script), str(tmp_path / "sweep"), str(out), *overrides],
                           capture_output=True, text=True)
        assert p.returncode == 0, p.stderr
        return _metrics(out / "0")

    orig = _metrics(run)
    same = reevaluate(tmp_path / "same")
    assert same["per_trajectory"]["return"] == orig["per_trajectory"]["return"]
    assert same["per_trajectory"]["optimality_percent"] == orig["per_trajectory"]["optimality_percent"]
    other = reevaluate(tmp_path / "other", "deriver.actions=[[-0.5,0.5]]")
    assert other["per_trajectory"]["return"] != orig["per_trajectory"]["return"]
    # the reference R^o is the run's own: R_t O_t is unchanged
    ro = np.array(orig["per_trajectory"]["return"]) * np.array(orig["per_trajectory"]["optimality_percent"])
    rn = np.array(other["per_trajectory"]["return"]) * np.array(other["per_trajectory"]["optimality_percent"])
    np.testing.assert_allclose(rn, ro, rtol=1e-12)
    assert "deriver.actions=[[-0.5,0.5]]" in other["overrides"]

    # a run interrupted during its evaluation (no metrics.json): its fit details were saved beside
    # model.json, and --references lends it the reference returns of a finished run
    import shutil

    assert _metrics(run)["regression"]["horizon"] == json.loads((run / "regression.json").read_text())["horizon"]
    cut = tmp_path / "unfinished" / "0"
    shutil.copytree(run, cut)
    (cut / "metrics.json").unlink()
    refused = subprocess.run([sys.executable, str(script), str(cut.parent), str(tmp_path / "u0")],
                             capture_output=True, text=True)
    assert refused.returncode != 0 and "no finished runs" in refused.stderr
    p = subprocess.run([sys.executable, str(script), str(cut.parent), str(tmp_path / "u1"), "--references", str(run)],
                       capture_output=True, text=True)
    assert p.returncode == 0, p.stderr
    lent = _metrics(tmp_path / "u1" / "0")
    assert lent["per_trajectory"]["return"] == orig["per_trajectory"]["return"]
    assert lent["per_trajectory"]["optimality_percent"] == orig["per_trajectory"]["optimality_percent"]
    assert lent["regression"]["horizon"] == orig["regression"]["horizon"]

    # evaluated on other states than its own: refused before the simulation (nothing written),
    # unless --references gives a finished run on those states; a fit-only run (one state) of the
    # same seed then repeats the full run's numbers
    more = subprocess.run([sys.executable, str(script), str(tmp_path / "sweep"), str(tmp_path / "m0"),
                           "eval.n_initial_states=2"], capture_output=True, text=True)
    assert more.returncode != 0 and "3 reference returns for 2 evaluation states" in more.stderr
    assert not (tmp_path / "m0").exists()
    one = tmp_path / "fitonly" / "0"
    res = esrl_cli(*small, "eval.n_initial_states=1", "hydra.run.dir=" + str(one))
    assert res.returncode == 0, res.stderr
    p = subprocess.run([sys.executable, str(script), str(one.parent), str(tmp_path / "f1"), "eval.n_initial_states=3",
                        "--references", str(run)], capture_output=True, text=True)
    assert p.returncode == 0, p.stderr
    full = _metrics(tmp_path / "f1" / "0")
    assert full["per_trajectory"]["return"] == orig["per_trajectory"]["return"]
    assert full["per_trajectory"]["optimality_percent"] == orig["per_trajectory"]["optimality_percent"]


def test_aggregate_on_policy_adds_optimal_trajectories_from_visited_states(esrl_cli, tmp_path):
    """benchmarks/aggregate_on_policy.py: the run's policy proposes states, the optimiser's
    successful trajectories from them join the training split, V is fitted again and evaluated
    with the run's own reference returns."""
    import subprocess
    import sys
    from pathlib import Path

    from esrl.trajopt.sampler import TrajectoryDataset

    small = ["learner=trajopt", "regressor=sngp", "fitter=horizon", "deriver=baseline", "env/reward=pendulum_ch5",
             "setup=pendulum", "learner.n_train_samples=40", "learner.n_train_trajectories=2",
             "learner.n_test_samples=20", "learner.n_test_trajectories=1", "regressor.generations=10",
             "regressor.population_size=60", "regressor.threads=1", "eval.n_initial_states=3",
             "eval.optimality=true", "deriver.actions=[[-2.0,0.0,2.0]]"]
    run = tmp_path / "run"
    res = esrl_cli(*small, "hydra.run.dir=" + str(run))
    assert res.returncode == 0, res.stderr
    script = Path(__file__).resolve().parents[2] / "benchmarks" / "aggregate_on_policy.py"
    out = tmp_path / "agg"
    p = subprocess.run([sys.executable, str(script), str(run), str(out), "--starts", "3", "--every", "10",
                        "--max-states", "4"], capture_output=True, text=True)
    assert p.returncode == 0, p.stderr
    m = _metrics(out)
    a = m["aggregation"]
    assert 1 <= a["optimised"] <= min(4, a["proposed"]) and 1 <= a["ok"] <= a["optimised"]  # ok >= 1: the checks below see added trajectories
    before, after = TrajectoryDataset.load(run / "dataset.npz"), TrajectoryDataset.load(out / "dataset.npz")
    assert after.n_trajectories("train") == before.n_trajectories("train") + a["ok"]
    assert after.n_trajectories("test") == before.n_trajectories("test")
    assert len(after.failed_status) == len(before.failed_status) + a["optimised"] - a["ok"]
    n = len(before.states)
    np.testing.assert_array_equal(after.states[:n], before.states)  # the original samples come first, unchanged
    # the new trajectories start at visited states, not at the data set's quasi-random ones
    new_x0 = after.traj_x0[len(before.traj_x0):]
    assert not np.any(np.all(np.isclose(new_x0[:, None], before.traj_x0[None]), axis=2))
    # evaluated on the run's evaluation states against the run's own reference returns
    orig = _metrics(run)
    assert m["per_trajectory"]["reference_return"] == orig["per_trajectory"]["reference_return"]
    assert len(m["per_trajectory"]["return"]) == len(orig["per_trajectory"]["return"])
    assert (out / "model.json").exists() and (out / "regression.json").exists()
    bad = subprocess.run([sys.executable, str(script), str(run), str(tmp_path / "bad"), "--every", "0"],
                         capture_output=True, text=True)
    assert bad.returncode != 0 and "--every = 0" in bad.stderr
