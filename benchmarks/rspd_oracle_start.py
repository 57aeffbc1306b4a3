"""Is a failing RSPD closed loop a search failure or a model failure? RSPD started on the optimum.

    python benchmarks/rspd_oracle_start.py RUN_DIR [dotlist overrides ...] --refs REFS.npz [--out FILE.json]
    python benchmarks/rspd_oracle_start.py RUN_DIR --refs REFS.npz --refs-only   # the references alone

For every evaluation initial state x0 of a finished run (its config, saved V model, estimated
horizon H and per-state results), two questions are asked of RSPD's own objective J (the value
of an H-step plan: path rewards, V at its end, the run's absorbing/penalty settings):

  1. At x0, does the optimal trajectory's first H actions (the reference trajectory optimisation
     of R_t^o) score higher than the first plan RSPD itself found? If so, the plan optimiser
     missed a plan its own model prefers: a *search* failure at the first step.
  2. Started on that optimal prefix (it is put in RSPD's plan cache at reset, so it is both a
     start of the first optimisation and the plan to beat), does the closed loop succeed? If it
     still fails, the model leads RSPD off even from the optimum: a *model* failure.

The reference trajectories depend only on the env, the trajectory optimiser and the evaluation
states, so they are computed once (esrl.trajopt.optimize, as for R_t^o; the drone's take about
10 minutes) and saved in REFS.npz for the other models of the same table (checked against the
run's evaluation states when loaded; the file holds arrays only and is read without pickle).
Printed: per state the run's success and return, J of both plans at x0, the oracle-started
loop's success and return, and the counts of the classes.
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np
from omegaconf import OmegaConf

import esrl.registry
from esrl import pipeline
from esrl.derivers.rspd import episode_key
from esrl.evaluation.metrics import summarize
from esrl.evaluation.simulate import simulate
from esrl.io.atomic import read_json
from esrl.models.serialization import load_symbolic_v
from esrl.trajopt.horizon import optimize


def reference_trajectories(p, refs_path: Path) -> tuple[np.ndarray, np.ndarray]:
    """(actions (K, T, m), ok (K,)) of the reference optimisation from every evaluation state,
    loaded from ``refs_path`` when it holds the same states and horizon, else computed and saved."""
    T = int(p.n_steps)
    if refs_path.exists():
        with np.load(refs_path, allow_pickle=False) as f:
            x0, U, ok = f["x0"], f["actions"], f["ok"]
        if x0.shape == p.x0.shape and np.array_equal(x0, p.x0) and U.shape[1] == T:
            return U, ok
        sys.exit(f"{refs_path} holds other evaluation states or another horizon than this run's: "
                 f"pass another --refs file")
    cfg = p.learner.trajopt_config(p.env)
    trajs = optimize(p.env, p.x0, cfg, np.random.default_rng(int(p.eval.initial_state_seed)), horizon=T, search=False)
    ok = np.array([t.ok for t in trajs])
    U = np.stack([t.actions if t.ok else np.zeros((T, p.env.n_actions)) for t in trajs])
    np.savez(refs_path, x0=p.x0, actions=U, ok=ok)
    return U, ok


def start_on(deriver, plans: dict[int, np.ndarray]) -> None:
    """Make ``deriver.reset`` put the plan of every known initial state in RSPD's plan cache."""
    plain_reset = deriver.reset

    def reset(x0):
        plain_reset(x0)
        H = deriver.config.horizon
        for i, row in enumerate(np.atleast_2d(x0)):
            U = plans.get(episode_key(row))
            if U is not None:
                deriver.cache[i] = U[:H]
                deriver.cache_len[i] = H
                deriver.index[i] = 0
    deriver.reset = reset


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("run", type=Path, help="a finished run (.hydra/config.yaml, model.json, metrics.json)")
    ap.add_argument("overrides", nargs="*", help="dotlist overrides of the run's config")
    ap.add_argument("--refs", type=Path, required=True, help="reference trajectories (.npz), made if missing")
    ap.add_argument("--out", type=Path, default=None, help="write the per-state numbers here (JSON)")
    ap.add_argument("--refs-only", action="store_true",
                    help="only make REFS.npz (the run's config suffices: start it beside the run's fit)")
    a = ap.parse_args()
    esrl.registry.load_all_plugins()
    cfg = OmegaConf.merge(OmegaConf.load(a.run / ".hydra/config.yaml"), OmegaConf.from_dotlist(a.overrides))
    p = pipeline.prepare(cfg)
    if cfg.deriver.name != "rspd" or not hasattr(p.learner, "trajopt_config"):
        sys.exit("this diagnosis needs deriver=rspd and learner=trajopt (the reference trajectories)")
    env, x0, T = p.env, p.x0, int(p.n_steps)
    t0 = time.perf_counter()
    U_ref, ok = reference_trajectories(p, a.refs)
    t_ref = time.perf_counter() - t0
    if a.refs_only:
        print(f"{a.refs}: {int(ok.sum())}/{len(ok)} reference trajectories ok, {t_ref:.1f} s")
        return
    metrics = read_json(a.run / "metrics.json")

    model = load_symbolic_v(a.run / "model.json")
    pipeline.use_model_horizon(p.deriver.config, (metrics.get("regression") or {}).get("horizon"))
    d = p.deriver
    d.bind(env, model)
    H = d.config.horizon

    # 1. the first step: J of RSPD's own first plan against J of the optimal prefix
    d.reset(x0)
    d.act(x0)
    J_rspd = np.asarray(d.last_info["v_cand"], dtype=np.float64)
    with np.errstate(all="ignore"):
        J_ref = np.asarray(d.objective(x0, U_ref[:, :H])[0], dtype=np.float64)
    J_ref = np.where(ok & np.isfinite(J_ref), J_ref, np.nan)

    # 2. the closed loop started on the optimal prefix
    d.bind(env, model)
    start_on(d, {episode_key(x0[i]): U_ref[i] for i in range(len(x0)) if ok[i]})
    t1 = time.perf_counter()
    sim = simulate(env, d, x0, T, batch_size=p.eval.batch_size)
    t_sim = time.perf_counter() - t1
    per = metrics["per_trajectory"]
    ref_R = (None if per.get("reference_return") is None  # a run without eval.optimality
             else np.asarray([np.nan if r is None else float(r) for r in per["reference_return"]]))
    oracle = summarize(env, sim.states, sim.rewards, reference_returns=ref_R, window=p.eval.success_steps,
                       band=p.eval.success_band)
    S_run = np.asarray(per["success"], dtype=bool)
    R_run = np.asarray(per["return"], dtype=np.float64)
    S_or = np.asarray(oracle["per_trajectory"]["success"], dtype=bool)
    R_or = np.asarray(oracle["per_trajectory"]["return"], dtype=np.float64)

    search = J_ref > J_rspd  # NaN compares False: a failed reference counts as no evidence
    fail = ~S_run & ok
    print("state  S_run  R_run        J_rspd(x0)   J_ref(x0)    S_oracle  R_oracle")
    for i in range(len(x0)):
        print(f"{i:5d}  {int(S_run[i]):5d}  {R_run[i]:11.2f}  {J_rspd[i]:11.2f}  {J_ref[i]:11.2f}  "
              f"{int(S_or[i]):8d}  {R_or[i]:9.2f}")
    g, go = metrics["aggregate"], oracle["aggregate"]
    classes = {
        "run_success": int(S_run.sum()),
        "oracle_success": int(S_or.sum()),
        "failures": int(fail.sum()),
        "failures_ref_scores_higher_at_x0": int((fail & search).sum()),
        "failures_fixed_by_oracle_start": int((fail & S_or).sum()),
        "failures_fixed_and_ref_higher": int((fail & S_or & search).sum()),
        "failures_not_fixed": int((fail & ~S_or).sum()),
        "successes_lost_by_oracle_start": int((S_run & ~S_or).sum()),
    }
    print(f"H = {H}; references ok {int(ok.sum())}/{len(x0)}")
    print(f"run:    S {g['success_percent']:.1f} %, median O {g['median_optimality_percent']}, "
          f"mean O {g['mean_optimality_percent']}")
    print(f"oracle: S {go['success_percent']:.1f} %, median O {go['median_optimality_percent']}, "
          f"mean O {go['mean_optimality_percent']}")
    print("classes: " + ", ".join(f"{k} {v}" for k, v in classes.items()))
    print(f"wall: references {t_ref:.1f} s, oracle loop {t_sim:.1f} s")
    if a.out:
        a.out.write_text(json.dumps({
            "run": str(a.run), "overrides": a.overrides, "horizon": H, "reference_ok": ok.tolist(),
            "run_success": S_run.tolist(), "run_return": R_run.tolist(),
            "J_rspd_x0": [None if not np.isfinite(v) else float(v) for v in J_rspd],
            "J_ref_x0": [None if not np.isfinite(v) else float(v) for v in J_ref],
            "oracle_success": S_or.tolist(), "oracle_return": R_or.tolist(),
            "oracle_aggregate": go, "run_aggregate": g, "classes": classes,
            "wall_s": {"references": t_ref, "oracle_loop": t_sim}}, indent=1), encoding="utf-8")


if __name__ == "__main__":
    main()
