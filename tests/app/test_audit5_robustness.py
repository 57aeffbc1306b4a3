"""Session 8 robustness audit (issue 5): in-process runs of the pipeline on tiny settings.

The tests of the defects found failed before their fixes (docs/session8/robustness_audit.md); the
others pin behaviour the audit checked and found right (configs that must still be accepted, Ctrl-C
during the simulation)."""
import numpy as np
import pytest
from hydra import compose, initialize_config_module
from hydra.core.global_hydra import GlobalHydra

import esrl
from esrl import pipeline
from esrl.evaluation import metrics as M
from esrl.io.mcap_log import read_trajectories
from esrl.registry import ConfigError
from esrl.schema import register_schema

from classic_cli import classic

#: the Baseline after learner=trajopt (no learned V, so no learned action set U)
BASELINE_U = ["deriver=baseline", "deriver.actions=[[-2.0,0.0,2.0]]"]
FAST = ["eval.n_initial_states=4", "eval.t_sim=0.5", "learner.counts=[11,11]", "output.progress_bar=false"]


def _cfg(*overrides, quick=True):
    GlobalHydra.instance().clear()
    register_schema()
    esrl.registry.load_all_plugins()
    with initialize_config_module(config_module="esrl.conf", version_base="1.3"):
        return compose("config", overrides=classic(list(overrides)) if quick else list(overrides))


def test_logged_episode_success_uses_the_runs_success_test(tmp_path):
    # 0.1 s = 10 steps: fewer than the default window of 25 states, so the default test says
    # "not successful" for every episode; the run's test (last 5 states, 99 % band) says
    # successful for every one. The MCAP summaries must carry the run's verdict.
    cfg = _cfg(*FAST, "eval.t_sim=0.1", "eval.success_steps=5", "eval.success_band=0.99")
    m = pipeline.run(cfg, tmp_path)
    trajs = read_trajectories(tmp_path / "trajectories.mcap")
    # independent check: every state of a 99 % band around the goal is inside the box anyway
    assert m["per_trajectory"]["success"] == [True] * 4
    assert [t.summary["success"] for t in trajs] == m["per_trajectory"]["success"]


def test_interrupt_during_simulation_keeps_model_and_finished_episodes(tmp_path, monkeypatch):
    # Ctrl-C in the second of two batches: the model file and the first batch's complete
    # episodes stay, the interrupted batch is logged as incomplete, the MCAP file is readable
    cfg = _cfg(*FAST, "eval.batch_size=2")
    from esrl.derivers.baseline import BaselineDeriver

    calls = {"n": 0}
    act = BaselineDeriver.act

    def interrupted_act(self, x):
        calls["n"] += 1
        if calls["n"] == 50 + 10:  # batch 1 has 50 steps; stop 10 steps into batch 2
            raise KeyboardInterrupt
        return act(self, x)

    monkeypatch.setattr(BaselineDeriver, "act", interrupted_act)
    with pytest.raises(KeyboardInterrupt):
        pipeline.run(cfg, tmp_path)
    assert (tmp_path / "fuzzy_v.npz").exists()
    assert not (tmp_path / "metrics.json").exists()
    trajs = read_trajectories(tmp_path / "trajectories.mcap")  # strict: the file was finished
    done = [t for t in trajs if t.summary is not None]
    partial = [t for t in trajs if t.summary is None]
    assert [t.episode for t in done] == [0, 1] and [len(t.rewards) for t in done] == [50, 50]
    assert [t.episode for t in partial] == [2, 3] and [len(t.rewards) for t in partial] == [9, 9]


# --- combinations that used to fail only after the (long) learning stage ----------------------
CLASSIC_SR = ["learner=fuzzy_vi", "~env/reward", "~setup", "deriver=baseline", "regressor=sngp"]
REFUSED = [
    # fitter needs point sets / arrays the learner's data do not have
    ([*CLASSIC_SR, "fitter=horizon"], ["fitter=horizon needs test, test_lengths", "learner=fuzzy_vi"]),
    ([*CLASSIC_SR, "fitter=gproxy"], ["fitter=gproxy needs next_all", "sr_data.next_all=true"]),
    ([*CLASSIC_SR, "fitter=proxy"], ["fitter=proxy needs next_all, order", "sr_data.next_all=true"]),
    (["deriver=baseline", "deriver.actions=[[-2,0,2]]", "fitter=gproxy"],
     ["fitter=gproxy needs next_all, best_action", "learner=trajopt"]),
    # the action set U of the Baseline comes with a learned V: trajopt learns none
    (["deriver=baseline", "fitter=mse"], ["deriver=baseline needs the action set U", "set deriver.actions"]),
    (["deriver=raw", "fitter=mse"], ["deriver=raw needs the action set U"]),
    # a deriver that needs the learned numeric V after a learner that learns none
    (["deriver=fuzzy_baseline", "fitter=mse"], ["deriver=fuzzy_baseline needs a V model",
                                                "learner=trajopt produces none"]),
    (["deriver=hybrid", "fitter=proxy"], ["deriver=hybrid needs the numeric V learned by the learner"]),
    # the Hybrid derivers need coverage flags, which only fitter=proxy attaches
    (["learner=fuzzy_vi", "~env/reward", "~setup", "deriver=hybrid", "regressor=sngp", "fitter=mse"],
     ["deriver=hybrid needs a V model with coverage", "fitter=mse"]),
    # sizes that must match the env's state dimensions
    ([*CLASSIC_SR, "fitter=mse", "sr_data.counts=[5]"], ["sr_data.counts = [5] has 1 entries", "2 state dimensions"]),
    (["learner=fuzzy_vi", "~env/reward", "~setup", "deriver=baseline", "regressor=fuzzy_bf", "fitter=mse",
      "regressor.counts=[5,5,5]"], ["regressor=fuzzy_bf: counts = [5, 5, 5] has 3 entries", "2 state dimensions"]),
    (["deriver=baseline", "learner.trajopt.state_dims=[2]"], ["trajopt.state_dims = [2] is invalid", "< 2"]),
    # a key that would be ignored: trajopt_config() replaces it by the learner's N_max
    (["deriver=baseline", "learner.trajopt.horizon_max=100"],
     ["trajopt.horizon_max = 100 is not used", "learner.horizon_max=100"]),
    (["deriver=rspd", "deriver.state_penalty=1", "deriver.state_penalty_dims=[5]"],
     ["state_penalty_dims = [5] is invalid for env=pendulum", "0..1"]),
    # seeds: numpy refuses negative ones only when the stage starts
    (["seed=-1"], ["seed = -1 is invalid", ">= 0"]),
    (["learner_seed=-2"], ["learner_seed = -2 is invalid"]),
    (["eval.initial_state_seed=-3"], ["eval.initial_state_seed = -3 is invalid", ">= 0"]),
    (["replicate=-1"], ["replicate = -1 is invalid"]),
]


@pytest.mark.parametrize("args,expected", REFUSED, ids=[" ".join(a) for a, _ in REFUSED])
def test_incompatible_choices_are_refused_at_prepare(args, expected):
    cfg = _cfg(*args, quick=False)
    with pytest.raises(ConfigError) as e:
        pipeline.prepare(cfg)
    for text in expected:
        assert text in str(e.value)


ACCEPTED = [
    [*CLASSIC_SR, "fitter=gproxy", "sr_data.next_all=true"],
    ["learner=fuzzy_vi", "~env/reward", "~setup", "deriver=hybrid", "regressor=sngp", "fitter=proxy",
     "sr_data.next_all=true"],
    ["learner=fuzzy_vi", "~env/reward", "~setup", "deriver=fuzzy_baseline", "regressor=sngp", "fitter=mse"],
    ["env=drone", "fitter=modeabc", "deriver=rspd"],  # the example
    ["deriver=qspd", "fitter=mse"],
    ["deriver=baseline", "deriver.actions=[[-2.0,0.0,2.0]]", "fitter=mse"],
    ["deriver=grid", "fitter=mse"],
    [*BASELINE_U, "learner.horizon_max=100", "learner.trajopt.horizon_max=100"],
]


@pytest.mark.parametrize("args", ACCEPTED, ids=[" ".join(a) for a in ACCEPTED])
def test_compatible_choices_still_prepare(args):
    pipeline.prepare(_cfg(*args, quick=False))


@pytest.mark.parametrize("next_all", [False, True])
def test_declared_fit_data_names_are_what_build_fit_data_builds(next_all):
    from esrl.learners.dataset import SampleConfig, build_fit_data, fit_data_names

    env = esrl.make("env", "pendulum")
    learner = esrl.make("learner", "fuzzy_vi", counts=[5, 5])
    model = learner.learn(env, 0).model
    sc = SampleConfig(counts=[4, 4], next_all=next_all)
    data = build_fit_data(env, learner, model, sc)
    assert set(data.point_sets) | set(data.arrays) == set(fit_data_names(sc))


def test_declared_fit_data_names_are_what_the_trajectory_data_set_builds():
    from esrl.trajopt.sampler import TrajectoryDataset

    env = esrl.make("env", "pendulum")
    ds = _tiny_dataset(env)  # two hand-made trajectories of 2 and 1 steps (train, test)
    data = ds.fit_data(env, support="sobol", n_support=4)
    assert set(data.point_sets) | set(data.arrays) == set(TrajectoryDataset.FIT_DATA_NAMES)
    learner = esrl.make("learner", "trajopt")
    assert learner.fit_data_names() == TrajectoryDataset.FIT_DATA_NAMES


# --- optimality references that failed -----------------------------------------------------------
def test_failed_reference_gives_nan_optimality_even_over_a_zero_return():
    # an episode that starts at the goal and stays there has return 0; without a reference
    # (NaN) its O_t is unknown, not infinite (which would make O_m infinite)
    o = M.optimality([0.0, -2.0, 0.0], [np.nan, np.nan, 0.0])
    assert np.isnan(o[0]) and np.isnan(o[1]) and o[2] == 100.0
    s = M.summarize(esrl.make("env", "pendulum"), np.zeros((2, 3, 2)), np.zeros((2, 2)),
                    reference_returns=[np.nan, 0.0])
    assert s["aggregate"]["mean_optimality_percent"] == 100.0


def test_run_records_which_reference_optimisations_failed(tmp_path, monkeypatch):
    import esrl.trajopt.sampler as sampler

    def fake_reference_returns(env, x0s, n_steps, config=None, seed=0):
        assert n_steps == 50 and len(x0s) == 4
        return np.array([np.nan, -1.0, np.nan, -2.0]), ["goal_not_reached", "ok", "not_converged", "ok"]

    monkeypatch.setattr(sampler, "reference_returns", fake_reference_returns)
    m = pipeline.run(_cfg(*FAST, "eval.optimality=true"), tmp_path)
    per, agg = m["per_trajectory"], m["aggregate"]
    assert per["reference_status"] == ["goal_not_reached", "ok", "not_converged", "ok"]
    assert agg["n_reference_failed"] == 2
    assert np.isnan(per["reference_return"][0]) and per["reference_return"][1] == -1.0
    R = per["return"]
    assert np.isnan(per["optimality_percent"][0]) and np.isnan(per["optimality_percent"][2])
    # O_m over the two defined O_t = R^o / R only
    assert agg["mean_optimality_percent"] == pytest.approx(np.mean([100 * -1.0 / R[1], 100 * -2.0 / R[3]]))


# --- shared caches -------------------------------------------------------------------------------
def _tiny_dataset(env):
    from esrl.trajopt.sampler import TrajectoryDataset

    S = np.array([[0.5, 0.0], [0.2, 0.0], [0.1, 0.0]])
    return TrajectoryDataset(
        states=S, actions=np.zeros((3, 1)), next_states=S * 0.5, rewards=-np.ones(3), step=np.array([0, 1, 0]),
        trajectory=np.array([0, 0, 1]), traj_split=np.array([0, 1], dtype=np.int8), traj_x0=S[[0, 2]],
        traj_horizon=np.array([2, 1]), traj_cost=np.array([2.0, 1.0]), traj_final=np.zeros((2, 2)),
        failed_x0=np.zeros((0, 2)), failed_status=np.array([], dtype=str), gamma=0.95, dt=env.dt)


def test_unwritable_stage_cache_does_not_lose_the_learned_data_set(tmp_path, monkeypatch, caplog):
    # the cache directory cannot be created (its parent is a file): the job keeps its own copy of
    # the data set and goes on (here into the regression, interrupted at once)
    from esrl.learners.base import LearnResult
    from esrl.learners.trajopt import TrajOptLearner

    (tmp_path / "afile").write_text("not a directory")

    def canned_learn(self, env, seed):
        self.dataset = _tiny_dataset(env)
        return LearnResult(model=None, info={"dataset": self.dataset})

    def interrupted_fit(*args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(TrajOptLearner, "learn", canned_learn)
    monkeypatch.setattr(pipeline, "fit_symbolic", interrupted_fit)
    cfg = _cfg(*BASELINE_U, "fitter=mse", "eval.n_initial_states=2",
               "output.progress_bar=false", f"output.stage_cache_dir={tmp_path}/afile/cache", quick=False)
    with pytest.raises(KeyboardInterrupt):
        pipeline.run(cfg, tmp_path / "run")
    from esrl.trajopt.sampler import TrajectoryDataset

    back = TrajectoryDataset.load(tmp_path / "run" / "dataset.npz")
    np.testing.assert_array_equal(back.states, _tiny_dataset(esrl.make("env", "pendulum")).states)
    assert "could not write the cache" in caplog.text


def test_model_cache_key_depends_on_the_learner_seed(tmp_path):
    # learner_seed picks the learner's data (trajopt: the sampled transitions); a fit on other
    # data must not be reused, whichever job of a sweep ran first
    base = ["fitter=mse", f"output.model_cache_dir={tmp_path}"]
    k0 = pipeline._model_cache_path(_cfg(*base, "learner_seed=0", quick=False))
    k1 = pipeline._model_cache_path(_cfg(*base, "learner_seed=1", quick=False))
    assert k0 != k1
    assert k0 == pipeline._model_cache_path(_cfg(*base, "learner_seed=0", quick=False))
    # unset: the learner uses ``seed``, which is in the key already
    assert pipeline._model_cache_path(_cfg(*base, "seed=0", quick=False)) != \
        pipeline._model_cache_path(_cfg(*base, "seed=1", quick=False))


def test_sampling_keys_ignored_by_the_trajopt_learner_are_reported(caplog):
    import logging

    with caplog.at_level(logging.WARNING, logger="esrl.pipeline"):
        pipeline.prepare(_cfg(*BASELINE_U, "sr_data.counts=[5,5]", quick=False))
    assert "sr_data.counts = [5, 5] is not used: learner=trajopt" in caplog.text
    caplog.clear()
    with caplog.at_level(logging.WARNING, logger="esrl.pipeline"):
        pipeline.prepare(_cfg(*BASELINE_U, "sr_data.support=halton", "sr_data.n_support=20", quick=False))
    assert "is not used" not in caplog.text


# --- Ctrl-C while sampling optimal trajectories --------------------------------------------------
def _fake_optimize(env, batches_before_interrupt):
    """optimize() stand-in: every state gives a verified-looking 2-step trajectory to the goal;
    Ctrl-C arrives in call number ``batches_before_interrupt + 1``."""
    from esrl.trajopt.horizon import Trajectory

    calls = {"n": 0}

    def optimize(env_, x0s, cfg, rng, horizon=None, search=True):
        calls["n"] += 1
        if calls["n"] > batches_before_interrupt:
            raise KeyboardInterrupt
        out = []
        for x0 in x0s:
            X = np.stack([x0, x0 / 2, np.zeros_like(x0)])
            out.append(Trajectory(x0=x0.copy(), states=X, next_states=X[1:], actions=np.zeros((2, 1)),
                                  rewards=np.array([-1.0, -0.5]), status="ok", horizon=2, cost=1.5))
        return out

    return optimize


def test_interrupted_sampling_keeps_the_finished_trajectories(tmp_path, monkeypatch):
    import esrl.trajopt.sampler as sampler
    from esrl.trajopt.sampler import TrajectoryDataset

    monkeypatch.setattr(sampler, "optimize", _fake_optimize(None, 1))
    # batches of 3 states; the targets need more than the first batch gives (3 trajectories)
    cfg = _cfg(*BASELINE_U, "fitter=mse", "eval.n_initial_states=2", "output.progress_bar=false",
               "learner.n_train_samples=40", "learner.n_train_trajectories=20", "learner.n_test_samples=4",
               "learner.n_test_trajectories=2", "learner.trajopt.batch_states=3", quick=False)
    with pytest.raises(KeyboardInterrupt):
        pipeline.run(cfg, tmp_path)
    assert not (tmp_path / "dataset.npz").exists()  # not a complete data set ...
    part = TrajectoryDataset.load(tmp_path / "dataset.partial.npz")  # ... but what was finished
    assert part.n_trajectories("train") == 3 and part.n_samples("train") == 6
    assert part.meta["interrupted"] is True
    x0 = sampler.quasi_random_states(esrl.make("env", "pendulum"), 3, "sobol", 0)
    np.testing.assert_array_equal(part.traj_x0, x0)  # the first batch's initial states (learner_seed 0)


# --- optional config groups: Hydra skips a missing choice silently --------------------------------
def _check_choices(*overrides):
    GlobalHydra.instance().clear()
    register_schema()
    esrl.registry.load_all_plugins()
    with initialize_config_module(config_module="esrl.conf", version_base="1.3"):
        cfg = compose("config", overrides=list(overrides), return_hydra_config=True)
        pipeline.check_optional_choices(dict(cfg.hydra.runtime.choices), GlobalHydra.instance().config_loader())


@pytest.mark.parametrize("override,expected", [
    ("bench=table2_1/magmn5", "table2_1/magman5"),
    ("env/reward=pendulum_ch22", "pendulum_ch2"),
    ("experiment=tabel5_3", "table5_3"),
    ("combo=ch4/sngp_modeabcd", "ch4/sngp_modeabc"),
    ("setup=pendulm", "pendulum"),
])
def test_a_missing_optional_choice_is_refused(override, expected):
    group, choice = override.split("=")
    with pytest.raises(ConfigError) as e:
        _check_choices(override)
    assert f"{group}={choice} does not exist" in str(e.value) and expected in str(e.value)


@pytest.mark.parametrize("overrides", [
    [], ["env=double_pendulum"],  # no chapter 5 reward / setting for it: the default may be missing
    ["env/reward=quadratic"],  # a reward plugin of the ConfigStore
    ["bench=table2_1/magman5"], ["experiment=table5_3"], ["combo=ch3/gproxy"], ["env=drone", "setup=drone"],
])
def test_existing_optional_choices_pass(overrides):
    _check_choices(*overrides)


def test_cli_refuses_a_misspelt_bench_before_any_work(esrl_cli):
    res = esrl_cli("bench=table2_1/magmn5", *FAST[:2])
    out = res.stdout + res.stderr
    assert res.returncode == 2, out
    assert "bench=table2_1/magmn5 does not exist" in out and "learning V" not in out


def test_interrupted_approximate_iteration_keeps_the_last_complete_v(tmp_path, monkeypatch):
    # Ctrl-C in the regression of iteration 3 of approx_pi: V_2 (the last complete iteration's
    # model) is saved, with the action set
    from esrl.learners.approx import ApproxLearner

    real = ApproxLearner.make_regressor
    calls = []

    class InterruptedThird:
        def __init__(self, inner):
            self.inner = inner

        def fit(self, data, fitter, seed, warm_start=None):
            res = self.inner.fit(data, fitter, seed, warm_start=warm_start)
            calls.append(res)
            if len(calls) == 3:
                res.info["stop"] = "interrupted"
            return res

    monkeypatch.setattr(ApproxLearner, "make_regressor", lambda self: InterruptedThird(real(self)))
    cfg = _cfg("combo=ch4/approx_pi_bf_mse", "env.dt=0.05", "deriver=baseline", "learner.counts=[5,5]",
               "learner.actions=[[-2,0,2]]", "learner.max_iterations=10", "learner.epsilon=1e-12",
               "learner.regressor_config.counts=[5,5]", "eval.n_initial_states=2", "output.progress_bar=false",
               "replicate=0", quick=False)
    with pytest.raises(KeyboardInterrupt):
        pipeline.run(cfg, tmp_path)
    v2 = calls[1].model
    path = tmp_path / pipeline.model_filename(v2)
    saved = type(v2).load(path)
    X = esrl.make("env", "pendulum").sample_initial_states(7, 0)
    np.testing.assert_array_equal(saved.value(X), v2.value(X))
    np.testing.assert_array_equal(saved.actions, [[-2.0], [0.0], [2.0]])
    assert not (tmp_path / "metrics.json").exists()


# --- files shared between jobs are written atomically ------------------------------------------
def test_reference_cache_and_fuzzy_models_are_written_through_unique_temporary_files(tmp_path, monkeypatch):
    # two jobs storing the same reference at once used the same temporary file name; now every
    # write goes to its own temporary file and is renamed over the target
    import tempfile

    from esrl.models.fuzzy import FuzzyV
    from esrl.regressors.fuzzy_bf import FuzzyBFV

    made = []
    real = tempfile.mkstemp

    def spy(*args, **kwargs):
        fd, name = real(*args, **kwargs)
        made.append(name)
        return fd, name

    monkeypatch.setattr(tempfile, "mkstemp", spy)
    pipeline._store_cached_reference(tmp_path / "ref", np.array([-1.0, np.nan]), ["ok", "not_converged"])
    pipeline._store_cached_reference(tmp_path / "ref", np.array([-2.0, np.nan]), ["ok", "not_converged"])
    returns, statuses = pipeline._load_cached_reference(tmp_path / "ref", 2)
    assert returns[0] == -2.0 and np.isnan(returns[1]) and statuses == ["ok", "not_converged"]
    assert len([m for m in made if "returns.npz" in m]) == 2  # one temporary file per write
    env = esrl.make("env", "pendulum")
    v = esrl.make("learner", "fuzzy_vi", counts=[5, 5]).learn(env, 0).model
    for name in ("v.npz", "v.json"):
        v.save(tmp_path / name)
        np.testing.assert_array_equal(FuzzyV.load(tmp_path / name).theta, v.theta)
    assert len([m for m in made if ".v." in m]) == 2
    assert sorted(p.name for p in tmp_path.iterdir()) == ["ref", "v.json", "v.npz"]  # no leftovers
    bf = FuzzyBFV(v.basis, np.r_[0.0, v.theta], np.arange(v.basis.size), v.actions, v.gamma)
    bf.save(tmp_path / "bf.npz")
    np.testing.assert_array_equal(FuzzyBFV.load(tmp_path / "bf.npz").value(env.goal[None]), bf.value(env.goal[None]))
    assert any(".bf.npz." in m for m in made)


def test_trajectory_optimisation_needs_a_symbolic_env_and_says_so_before_any_work(monkeypatch):
    # an env without symbolic_dynamics (e.g. a third-party plugin): learner=trajopt and
    # eval.optimality (run after the whole simulation) are refused at prepare
    from esrl.envs.base import Env
    from esrl.envs.pendulum import Pendulum

    monkeypatch.setattr(Pendulum, "symbolic_dynamics", Env.symbolic_dynamics)
    with pytest.raises(ConfigError, match="learner=trajopt needs the env's symbolic model"):
        pipeline.prepare(_cfg("deriver=baseline", "fitter=mse", quick=False))
    with pytest.raises(ConfigError, match="eval.optimality .* needs the env's symbolic model"):
        pipeline.prepare(_cfg(*FAST, "eval.optimality=true"))
    pipeline.prepare(_cfg(*FAST))  # without optimality the quick pipeline does not need it


def test_reevaluate_takes_the_stored_reference_returns():
    # R^o = R O / 100 cannot recover R^o where R = 0 (O = inf); the stored R^o can
    import importlib.util
    from pathlib import Path

    path = Path(__file__).resolve().parents[2] / "benchmarks" / "reevaluate.py"
    spec = importlib.util.spec_from_file_location("reevaluate_audit5", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    old = {"per_trajectory": {"return": [0.0, -2.0], "optimality_percent": [float("inf"), 50.0]}}
    ro = mod.reference_of(old)
    assert np.isnan(ro[0]) and ro[1] == -1.0
    new = {"per_trajectory": {**old["per_trajectory"], "reference_return": [-1.0, -1.0]}}
    np.testing.assert_array_equal(mod.reference_of(new), [-1.0, -1.0])
