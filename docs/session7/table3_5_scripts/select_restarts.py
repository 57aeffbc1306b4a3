"""Table 3.5 magman: regressor.restarts=R select=closed_loop emulated from independent plain runs.

Restart r of seed s is, bit for bit, the plain run of seed restart_seed(s, r) (checked in
docs/session7/table3_5.md: pipeline restarts=2 vs the plain runs, identical model.json), and
restart 0 is the plain run of seed s itself, i.e. session 5's 500-generation fit. So every
candidate is fitted once, evaluated once on the 100 evaluation states (its own I), and the
selection below ranks the candidates of a seed exactly as SNGPRegressor._fit does: make_check
(deriver=raw, 100 validation states of select_seed 0, disjoint from the evaluation states),
then select_run(..., "closed_loop") (success, mean return, lower fitness, earlier restart).

usage: [SEEDS=0,1,...] select_restarts.py <restart sweep dir> [R ...]   (per-seed tables for each R)
"""
from __future__ import annotations

import json
import os
import sys
from pathlib import Path

import numpy as np
from hydra import compose, initialize_config_module

from esrl.derivers.proxy import FuzzyBaselineDeriver
from esrl.evaluation.metrics import performance_ratio
from esrl.models.symbolic import SymbolicV
from esrl.pipeline import prepare
from esrl.regressors.sngp.plugin import restart_seed, select_run
from esrl.regressors.sngp.select import make_check

S5 = Path("/work/main/outputs/multirun/s5_issue4")


def metrics(d: Path) -> dict:
    return json.loads((d / "metrics.json").read_text())


def fit_job(s: int) -> Path:
    """Session 5's fuzzy_baseline job of seed s (it made the fit its raw job reused)."""
    return S5 / "t35_magman_500_seed2_fix" / "0" if s == 2 else S5 / "t35_magman_500" / str(s)


def main(sweep: Path, Rs: list[int]) -> None:
    from esrl import registry
    from esrl.schema import register_schema

    register_schema()
    registry.load_all_plugins()  # as python -m esrl does before composing
    with initialize_config_module(config_module="esrl.conf", version_base=None):
        cfg = compose("config", overrides=["experiment=table3_5", "bench=table3_4/magman", "deriver=raw", "seed=0",
                                           "regressor.prune_tol=null", "regressor.restarts=3",
                                           "regressor.select=closed_loop"])
    p = prepare(cfg)
    fuzzy = p.learner.learn(p.env, 0).model
    check = make_check(p.env, p.deriver, p.n_steps, p.eval.success_steps, p.eval.success_band,
                       cfg.regressor.select_states, cfg.regressor.select_seed, eval_states=p.x0,
                       actions=fuzzy.actions, fallback_model=fuzzy)
    base = metrics(S5 / "t35_magman_500" / "0")
    assert base["deriver"] == "fuzzy_baseline"
    b_ret = base["per_trajectory"]["return"]
    base_check = make_check(p.env, FuzzyBaselineDeriver(p.deriver.config), p.n_steps, p.eval.success_steps,
                            p.eval.success_band, cfg.regressor.select_states, cfg.regressor.select_seed,
                            eval_states=p.x0, actions=fuzzy.actions)
    # candidates: restart 0 = session 5's run of seed s (seed 2: the rerun with the refit fix)
    jobs = {}
    for d in sorted(sweep.iterdir()):
        if (d / "metrics.json").exists():
            jobs[int(metrics(d)["seed"])] = d
    memo_path = sweep.parent / (sweep.name + "_check_scores.json")
    memo = json.loads(memo_path.read_text()) if memo_path.exists() else {}
    rows = []
    for s in [int(v) for v in os.environ.get("SEEDS", "0,1,2,3,4,5,6,7,8,9").split(",")]:
        d0 = S5 / "t35_magman_500_seed2_fix" / "1" if s == 2 else S5 / "t35_magman_500" / str(10 + s)
        cands = [d0] + [jobs.get(restart_seed(s, r)) for r in (1, 2)]
        row = {"seed": s, "cands": []}
        for r, d in enumerate(cands):
            if d is None:
                break
            m = metrics(d)
            assert m["deriver"] == "raw" and int(m["seed"]) == restart_seed(s, r), (d, m["seed"])
            key = str(Path(d).resolve())
            if key not in memo:  # the check is deterministic: keep its scores between calls
                memo[key] = check(SymbolicV.load(d / "model.json"))
                memo_path.write_text(json.dumps(memo, indent=1))
            sc = memo[key]
            row["cands"].append({"r": r, "dir": str(d), "fitness": m["regression"]["fitness"], "score": sc,
                                 "I": performance_ratio(b_ret, m["per_trajectory"]["return"]),
                                 "D": m["aggregate"]["mean_final_distance"],
                                 # session 5's raw jobs reused the fit of the fuzzy_baseline job
                                 "fit_s": m["timings"]["regress_s"] or metrics(fit_job(s) if r == 0 else d)["timings"]["regress_s"],
                                 "success": m["aggregate"].get("success_percent")})
        rows.append(row)
        print(json.dumps(row), flush=True)
    print("Baseline on the validation states:", json.dumps(base_check(fuzzy)))
    for R in Rs:
        Is, Ds, used = [], [], []
        print(f"\nR = {R}: seed, candidates (r: val success/mean return, eval I), selected r, I, D")
        for row in rows:
            c = row["cands"][:R]
            if len(c) < R:
                print(f"  seed {row['seed']}: only {len(c)} candidates, skipped")
                continue
            k = select_run([{"fitness": x["fitness"]} for x in c], [x["score"] for x in c], "closed_loop")
            Is.append(c[k]["I"]); Ds.append(c[k]["D"]); used.append(row["seed"])
            desc = "; ".join(f"r{x['r']}: {100 * x['score']['success']:.0f}%/{x['score']['mean_return']:.2f}, "
                             f"I {x['I']:.1f}" for x in c)
            fit = sum(x["fit_s"] for x in c)
            fits = " + ".join(format(x["fit_s"], ".0f") for x in c)
            print(f"  seed {row['seed']}: {desc} -> r{k}, I {c[k]['I']:.1f} %, D {c[k]['D']:.4f}, "
                  f"fits {fits} = {fit:.0f} s")
        if Is:
            print(f"R = {R}: seeds {used}: median I {np.median(Is):.1f} %, median D {np.median(Ds):.4f}, "
                  f"per seed I {' '.join(f'{v:.1f}' for v in Is)}")


if __name__ == "__main__":
    main(Path(sys.argv[1]), [int(a) for a in sys.argv[2:]] or [1, 2, 3])
