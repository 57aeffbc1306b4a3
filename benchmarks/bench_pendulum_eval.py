"""Time (and optionally profile) the RSPD evaluation stage of one Table 5.3 pendulum model alone.

Composes ``experiment=table5_3`` like ``python -m esrl``, loads a saved V model (model.json of a
run), sets the deriver's horizon like the pipeline (H = max(estimated, min_model_horizon)) and runs
``esrl.evaluation.simulate`` on the 50 evaluation states; prints wall / CPU time with the load,
the returns' checksum, S and the median return, and with ``--save`` writes the rewards (for
bit-identity checks between code versions).

Run:  python benchmarks/bench_pendulum_eval.py MODEL_JSON [--horizon-estimate 6] [--steps 150]
      [--profile out.prof] [--save rewards.npy] [--no-fused] [overrides ...]
"""
from __future__ import annotations

import argparse
import os
import time

import numpy as np


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("model")
    ap.add_argument("--horizon-estimate", type=int, default=6)
    ap.add_argument("--steps", type=int, default=None, help="default: eval.t_sim / dt")
    ap.add_argument("--profile", default=None)
    ap.add_argument("--save", default=None)
    ap.add_argument("--reference", default=None,
                    help="a run's metrics.json: O_t from its returns and optimality (R_o = O R / 100), and "
                         "the per-state return differences to that run")
    ap.add_argument("--warm", action="store_true", help="compile V (value, value_and_grad) before timing")
    ap.add_argument("--no-fused", action="store_true", help="the stage-wise prediction model (ModelStep fused=False)")
    ap.add_argument("overrides", nargs="*")
    args = ap.parse_args()

    from hydra import compose, initialize_config_module

    import esrl
    from esrl.evaluation.simulate import simulate
    from esrl.models.serialization import load_symbolic_v
    from esrl.pipeline import model_horizon, prepare
    from esrl.schema import register_schema

    if args.no_fused:
        import esrl.derivers.model_step as model_step

        model_step.FUSED_MAX_OPS = -1
    register_schema()
    esrl.registry.load_all_plugins()
    with initialize_config_module(config_module="esrl.conf", version_base="1.3"):
        cfg = compose("config", overrides=["experiment=table5_3", "replicate=0", *args.overrides])
    p = prepare(cfg)
    model = load_symbolic_v(args.model)
    p.deriver.config.horizon = model_horizon(p.deriver.config, args.horizon_estimate)
    p.deriver.bind(p.env, model)
    n_steps = args.steps or p.n_steps
    print(f"H = {p.deriver.config.horizon}, model {p.deriver.config.model}, {len(p.x0)} states x {n_steps} steps; "
          f"load before {os.getloadavg()}")
    if args.warm:
        model.value(p.x0)
        model.value_and_grad(p.x0)
    prof = None
    if args.profile:
        import cProfile

        prof = cProfile.Profile()
        prof.enable()
    t0, c0 = time.perf_counter(), time.process_time()
    sim = simulate(p.env, p.deriver, p.x0, n_steps, value_fn=model.value, batch_size=p.eval.batch_size)
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    if prof is not None:
        prof.disable()
        prof.dump_stats(args.profile)
    R = sim.rewards.sum(axis=1)
    from esrl.evaluation.metrics import summarize

    m = summarize(p.env, sim.states, sim.rewards, runtimes=sim.runtimes, window=p.eval.success_steps,
                  band=p.eval.success_band)
    agg = m["aggregate"]
    print(f"wall {wall:.2f} s, cpu {cpu:.2f} s, load after {os.getloadavg()}")
    print(f"sum R {R.sum():.12g}, median R {np.median(R):.6f}, S {agg['success_percent']} %")
    if args.save:
        np.save(args.save, sim.rewards)
    if args.reference:
        import json

        with open(args.reference) as fh:
            per = json.load(fh)["per_trajectory"]
        R_ref = np.array(per["return"], dtype=np.float64)
        R_opt = R_ref * np.array(per["optimality_percent"], dtype=np.float64) / 100.0  # O = R_o / R
        from esrl.evaluation.metrics import optimality

        O = optimality(R, R_opt)
        print(f"median O {np.nanmedian(O):.4f} %, mean O {np.nanmean(O):.4f} %; vs the reference run: "
              f"{int(np.sum(R != R_ref))} of {len(R)} returns differ, max |dR| {np.abs(R - R_ref).max():.3g}, "
              f"median R there {np.median(R_ref):.6f}")


if __name__ == "__main__":
    main()
