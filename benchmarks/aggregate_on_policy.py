"""On-policy data aggregation for an ESRL run (beyond the thesis; DAgger-style): add optimal
trajectories from the states the run's own policy visits, fit again, evaluate again.

    python benchmarks/aggregate_on_policy.py JOB OUT [--starts 20] [--every 50] [--max-states 60]
        [--dataset PATH] [dotlist overrides ...]

The thesis samples optimal trajectories only from quasi-random initial states (5.2), so the fitted
V is trained where optimal trajectories go, not where its own RSPD policy goes (the drone's
closed loops come down far from the goal, in states no optimal trajectory visits). This script:

1. runs JOB's policy (its saved V, its fit's H, JOB's config + overrides) from ``--starts`` new
   initial states: the continuation of the learner's quasi-random sequence after the states its
   data set drew, so neither its training/test states nor the evaluation states;
2. takes the visited states every ``--every`` steps that are not frozen (crashed) and not yet in
   the goal band (at most ``--max-states`` of them, a seeded subsample);
3. optimises a trajectory from each (the learner's trajectory optimisation; failures are counted
   and dropped, as in the sampler) and adds the successful ones to the training split;
4. fits V again (same regressor, fitter and seed) on the merged data set and evaluates it on the
   evaluation states with JOB's reference returns.

OUT gets dataset.npz (merged), model.json, regression.json, metrics.json and .hydra/config.yaml,
so ``python -m esrl.report`` and ``benchmarks/reevaluate.py`` read it like a run.
"""
from __future__ import annotations

import argparse
import json
import logging
import time
from pathlib import Path

import numpy as np
from omegaconf import OmegaConf

from esrl import pipeline
from esrl.evaluation.metrics import summarize, within_band
from esrl.evaluation.simulate import simulate
from esrl.io.atomic import read_json, write_json_atomic
from esrl.models.serialization import load_symbolic_v
from esrl.trajopt.horizon import optimize
from esrl.trajopt.sampler import TrajectoryDataset, quasi_random_states
from reevaluate import reference_of  # benchmarks/reevaluate.py: JOB's R_t^o, also for older runs

log = logging.getLogger("aggregate_on_policy")


def visited_states(env, states: np.ndarray, every: int, band: float) -> np.ndarray:
    """States of closed-loop trajectories (K, T+1, n) at steps every, 2 every, ... that the
    policy can still leave (not frozen) and that are not yet in the goal band. States outside the
    state box are kept: the optimiser constrains only its ``state_dims`` and refuses a start that
    violates them (a failure, dropped)."""
    picks = states[:, every::every].reshape(-1, states.shape[-1])
    keep = ~env.frozen(picks) & ~within_band(env, picks, band) & np.all(np.isfinite(picks), axis=1)
    return picks[keep]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("job", type=Path, help="a finished ESRL run (model.json, metrics.json, dataset.npz)")
    ap.add_argument("out", type=Path)
    ap.add_argument("overrides", nargs="*", help="dotlist overrides of JOB's config (policy, fit and evaluation)")
    ap.add_argument("--dataset", type=Path, default=None,
                    help="JOB's data set if it is not JOB/dataset.npz (e.g. the stage cache's dataset.npz)")
    ap.add_argument("--starts", type=int, default=20, help="closed-loop rollouts that propose states")
    ap.add_argument("--every", type=int, default=50, help="take a visited state every this many steps")
    ap.add_argument("--max-states", type=int, default=60,
                    help="optimise from at most this many of the proposed states (a seeded subsample)")
    a = ap.parse_intermixed_args()
    if min(a.starts, a.every, a.max_states) < 1:
        raise SystemExit(f"--starts = {a.starts}, --every = {a.every} and --max-states = {a.max_states} must be >= 1")
    if a.out.resolve() == a.job.resolve():
        raise SystemExit("OUT must differ from JOB (JOB's files are kept)")
    logging.basicConfig(level=logging.INFO, format="[%(asctime)s][%(name)s][%(levelname)s] - %(message)s")
    cfg = OmegaConf.merge(OmegaConf.load(a.job / ".hydra/config.yaml"), OmegaConf.from_dotlist(a.overrides))
    p = pipeline.prepare(cfg)  # config errors surface here, before any simulation
    if not hasattr(p.learner, "trajopt_config"):
        raise SystemExit(f"{a.job}: learner={p.learner.plugin_name} has no trajectory optimisation (use learner=trajopt)")
    original = read_json(a.job / "metrics.json")
    ds = TrajectoryDataset.load(a.dataset or a.job / "dataset.npz")
    model = load_symbolic_v(a.job / "model.json")
    pipeline.use_model_horizon(p.deriver.config, (original.get("regression") or {}).get("horizon"))
    a.out.mkdir(parents=True, exist_ok=True)
    timings: dict[str, float] = {}

    # 1-2. where the policy goes
    c = p.learner.config
    seed = (int(cfg.seed) if cfg.get("learner_seed") is None else int(cfg.learner_seed)) + int(c.seed)
    drawn = int(ds.meta.get("initial_states_drawn", 0))
    x_new = quasi_random_states(p.env, a.starts, c.sampler, seed, skip=drawn)
    p.deriver.bind(p.env, model)
    t0 = time.perf_counter()
    roll = simulate(p.env, p.deriver, x_new, p.n_steps, value_fn=model.value, batch_size=p.eval.batch_size)
    timings["rollouts_s"] = time.perf_counter() - t0
    X_visit = visited_states(p.env, roll.states, a.every, p.eval.success_band)
    proposed = len(X_visit)
    if proposed > a.max_states:
        X_visit = X_visit[np.sort(np.random.default_rng(seed).choice(proposed, a.max_states, replace=False))]
    log.info("%d rollouts (%.0f s): %d visited states proposed, %d kept", a.starts, timings["rollouts_s"], proposed,
             len(X_visit))

    # 3. optimal trajectories from them
    t0 = time.perf_counter()
    trajs = optimize(p.env, X_visit, p.learner.trajopt_config(p.env), np.random.default_rng(seed + 1))
    timings["trajopt_s"] = time.perf_counter() - t0
    ok = [t for t in trajs if t.ok]
    failed = [t for t in trajs if not t.ok]
    log.info("trajopt: %d of %d ok (%.0f s)", len(ok), len(trajs), timings["trajopt_s"])
    extra = TrajectoryDataset.from_trajectories(p.env, ok, [], failed, ds.gamma,
                                                {"on_policy_from": str(a.job), "starts": a.starts, "every": a.every,
                                                 "max_states": a.max_states})
    merged = ds.merged(extra)
    merged.save(a.out / "dataset.npz")

    # 4. fit again and evaluate
    p.learner.restore(merged)
    model2, timings["regress_s"], sr_info = pipeline.fit_symbolic(p, None, int(cfg.seed), a.out, save=True)
    write_json_atomic(a.out / "regression.json", pipeline._jsonable(sr_info))
    h2 = sr_info.get("horizon")
    pipeline.use_model_horizon(p.deriver.config, h2)
    p.deriver.bind(p.env, model2)
    t0 = time.perf_counter()
    sim = simulate(p.env, p.deriver, p.x0, p.n_steps, value_fn=model2.value, batch_size=p.eval.batch_size)
    timings["simulate_s"] = time.perf_counter() - t0
    metrics = summarize(p.env, sim.states, sim.rewards, runtimes=sim.runtimes, reference_returns=reference_of(original),
                        window=p.eval.success_steps, band=p.eval.success_band)
    for key in ("reference_status", "reference_return"):  # the same references as JOB
        if key in original.get("per_trajectory", {}):
            metrics["per_trajectory"][key] = original["per_trajectory"][key]
    result = {**original, **metrics, "regression": sr_info, "learner_info": merged.summary(),
              "aggregated_from": str(a.job), "overrides": a.overrides,
              "aggregation": {"starts": a.starts, "every": a.every, "proposed": proposed, "optimised": len(X_visit),
                              "ok": len(ok)},
              "timings": timings}
    (a.out / ".hydra").mkdir(parents=True, exist_ok=True)
    (a.out / ".hydra" / "config.yaml").write_text(OmegaConf.to_yaml(cfg), encoding="utf-8")
    write_json_atomic(a.out / "metrics.json", result)
    g = metrics["aggregate"]
    print(json.dumps({"S": g["success_percent"], "median_O": g["median_optimality_percent"],
                      "mean_O": g["mean_optimality_percent"], "H": h2, "added_trajectories": len(ok),
                      "timings": timings}, indent=1))


if __name__ == "__main__":
    main()
