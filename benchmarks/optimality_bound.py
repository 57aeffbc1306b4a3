"""How high can the optimality level O_t = R_t^o / R_t go on a benchmark? An estimate of the best
return of *any* policy from each evaluation state, to read a target such as Table 5.5's median
O >= 100.6 % against.

    python benchmarks/optimality_bound.py RUN_DIR [dotlist overrides ...] [--out FILE.json]

R_t^o is the return of the reference trajectory optimisation (problem (5.2) over the whole
episode, x_N at the goal). A policy can beat it only where that is not the best return of the
episode: where ending exactly at the goal costs more than it gives, or where the optimiser
stopped in a local optimum. So every state's best return is searched for, over the episode's
T steps, with the terminal condition dropped and with only the state limits the env itself
enforces (its post_step: rail stops, the crash freeze), from two warm starts:

  - the reference trajectory's own actions (esrl.trajopt.optimize, as for R_t^o), and
  - the actions RSPD applied in the run's closed loop (its saved model, re-simulated),

each polished by the same box-constrained iLQR (esrl.trajopt.ilqr.solve, terminal="free").
R_best is the best return among the reference, the closed loop and the two polished plans
(their return in the optimiser's model: the env's RK4 step and post_step; an open-loop replay on
env.step, also saved, differs by rounding only), and O_max = R_t^o / R_best is the highest O_t
this search found any action sequence to reach. Local search from two starts gives an achievable
return, not a proof of optimality: a policy could still do better than R_best, so O_max is a
lower estimate of the true upper bound. Printed: per-state O and O_max, and their medians.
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
from esrl.evaluation.simulate import simulate
from esrl.models.serialization import load_symbolic_v
from esrl.trajopt.horizon import optimize
from esrl.trajopt.ilqr import solve
from esrl.trajopt.problem import Problem


def replay_returns(env, x0: np.ndarray, U: np.ndarray) -> np.ndarray:
    """The true return of open-loop action sequences U (K, T, m) from x0 (K, n) on env.step."""
    x = np.array(x0, dtype=np.float64)
    total = np.zeros(len(x))
    for k in range(U.shape[1]):
        xn = env.step(x, U[:, k])
        total += np.asarray(env.reward(x, U[:, k], xn), dtype=np.float64)
        x = xn
    return total


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("run", type=Path, help="a finished run (.hydra/config.yaml, model.json, metrics.json)")
    ap.add_argument("overrides", nargs="*", help="dotlist overrides of the run's config")
    ap.add_argument("--out", type=Path, default=None, help="write the per-state numbers here (JSON)")
    a = ap.parse_args()
    esrl.registry.load_all_plugins()
    cfg = OmegaConf.merge(OmegaConf.load(a.run / ".hydra/config.yaml"), OmegaConf.from_dotlist(a.overrides))
    p = pipeline.prepare(cfg)
    if not hasattr(p.learner, "trajopt_config"):
        sys.exit(f"learner {cfg.learner.name!r} has no trajectory optimiser: the bound needs learner=trajopt")
    metrics = json.loads((a.run / "metrics.json").read_text(encoding="utf-8"))
    env, x0, T = p.env, p.x0, int(p.n_steps)
    t0 = time.perf_counter()

    # RSPD's closed loop, as in the run (the same model, horizon and states)
    model = load_symbolic_v(a.run / "model.json")
    pipeline.use_model_horizon(p.deriver.config, (metrics.get("regression") or {}).get("horizon"))
    p.deriver.bind(env, model)
    sim = simulate(env, p.deriver, x0, T, batch_size=p.eval.batch_size)
    R = sim.returns
    t_sim = time.perf_counter() - t0

    # the reference trajectories, computed as for R_t^o (same optimiser, seed and horizon)
    ref_cfg = p.learner.trajopt_config(env)
    refs = optimize(env, x0, ref_cfg, np.random.default_rng(int(p.eval.initial_state_seed)), horizon=T, search=False)
    ok = np.array([t.ok for t in refs])
    R_ref = np.array([float(np.sum(t.rewards)) if t.ok else np.nan for t in refs])
    U_ref = np.stack([t.actions if t.ok else sim.actions[i] for i, t in enumerate(refs)])
    t_ref = time.perf_counter() - t0 - t_sim

    # both starts polished without the terminal condition, with the env's own limits only
    prob = Problem(env, T, convexify=ref_cfg.solver.convexify, state_constraints=False, terminal="free",
                   post_step=True, kernel=ref_cfg.solver.kernel)
    starts = np.concatenate([U_ref, sim.actions])
    res = solve(prob, np.concatenate([x0, x0]), starts, ref_cfg.solver)
    K = len(x0)
    # the polished plans' returns in the optimiser's model (env.integrate + post_step, angles not
    # wrapped); their open-loop replay on env.step differs only by rounding, which an unstable
    # system (the upright pendulum) amplifies (~1e-5 relative over 150 steps), so it is kept as a check
    polished = -res.cost
    replayed = replay_returns(env, np.concatenate([x0, x0]), res.U)
    candidates = np.stack([np.where(ok, R_ref, -np.inf), R, polished[:K], polished[K:]])
    candidates = np.where(np.isfinite(candidates), candidates, -np.inf)
    R_best = candidates.max(axis=0)
    with np.errstate(invalid="ignore", divide="ignore"):
        O = np.where(ok, 100.0 * R_ref / R, np.nan)
        O_max = np.where(ok, 100.0 * R_ref / R_best, np.nan)
    elapsed = time.perf_counter() - t0

    np.set_printoptions(precision=2, suppress=True, linewidth=120)
    print("state   R_ref        R_rspd       R_best       O_rspd %  O_max %  best of")
    names = ("ref", "rspd", "ref+polish", "rspd+polish")
    for i in range(K):
        print(f"{i:5d} {R_ref[i]:12.2f} {R[i]:12.2f} {R_best[i]:12.2f} {O[i]:9.2f} {O_max[i]:8.2f}  "
              f"{names[int(candidates[:, i].argmax())]}")
    print(f"references ok: {int(ok.sum())}/{K}; reference R_t^o equal to the run's: "
          f"{np.allclose(R_ref[ok], np.asarray(metrics['per_trajectory']['reference_return'], dtype=float)[ok])}")
    gain = (R_best - R_ref) / np.abs(R_ref)
    print(f"median O (RSPD) {np.nanmedian(O):.2f} %, median O_max {np.nanmedian(O_max):.4f} %, "
          f"max O_max {np.nanmax(O_max):.4f} %; R_best above R_t^o by at most {100 * np.nanmax(gain):.3g} % "
          f"(median {100 * np.nanmedian(gain):.3g} %)")
    print(f"wall: simulate {t_sim:.1f} s, references {t_ref:.1f} s, total {elapsed:.1f} s")
    if a.out:
        a.out.write_text(json.dumps({"run": str(a.run), "overrides": a.overrides, "reference_return": R_ref.tolist(),
                                     "rspd_return": R.tolist(), "best_return": R_best.tolist(),
                                     "optimality_percent": O.tolist(), "optimality_max_percent": O_max.tolist(),
                                     "best_of": [names[int(j)] for j in candidates.argmax(axis=0)],
                                     "polished_replayed_on_env_step": {"ref+polish": replayed[:K].tolist(),
                                                                       "rspd+polish": replayed[K:].tolist()},
                                     "candidate_returns": dict(zip(names, np.where(np.isfinite(candidates), candidates,
                                                                              None).tolist())),
                                     "wall_s": elapsed}, indent=1), encoding="utf-8")


if __name__ == "__main__":
    main()
