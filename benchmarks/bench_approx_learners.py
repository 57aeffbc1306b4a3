"""Algorithm 6 as a learner on the pendulum (issue 5): ModeABC against MSE inside the loop.

Rows (all on bench=table4_1/pendulum: Ts 0.02 s, 11 actions, gamma 0.95, reward (4.19), T_sim
3 s, the same 100 initial states for every row, deriver=baseline):

- ``fuzzy_vi``: the near-optimal reference (fuzzy V-iteration, 61x61 grid), no regression.
- ``ESRL (fuzzy_vi + SNGP ModeABC)``: the thesis' chapter 4 method, combo=ch4/sngp_modeabc (SNGP
  fitted once to the near-optimal V on 31x31 samples), with this benchmark's reduced SNGP budget.
- ``approx_pi`` / ``approx_vi`` x {sngp, fuzzy_bf} x {mse, modeabc}: Algorithm 6 with the
  regressor and fitter inside every iteration (combo=ch4/approx_<form>_<regressor>_<fitter>),
  no fuzzy V-iteration at all. approx_vi has no ModeABC row: ModeABC is a policy-iteration-form
  fitter (section 4.4; V-iteration approximators are left open in 4.3.5).

Printed per row: success rate, mean / median return, iterations (and whether the V-change
criterion was met), final V change, failed fits (non-finite fitness, V kept), learn and total
wall time. Every row goes through
``esrl.pipeline.run`` (the same code as ``python -m esrl bench=table4_1/pendulum combo=...``).

Run:  python benchmarks/bench_approx_learners.py [--rows ...] [--quick] [--out DIR]
(``--quick``: fewer iterations / generations, a smoke test of a few minutes.)
Timings on the shared 2-core machine: the load average is printed before and after.
"""
from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # before numpy is imported

import argparse  # noqa: E402
import contextlib  # noqa: E402
import io  # noqa: E402
import logging  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402

#: name -> (combo or None, extra overrides)
ESRL_SNGP = ["regressor.population_size=500", "regressor.generations=200", "regressor.time_budget_s=60"]
ROWS: dict[str, tuple[str | None, list[str]]] = {
    "fuzzy_vi": (None, []),
    "esrl_sngp_modeabc": ("ch4/sngp_modeabc", ESRL_SNGP),
    "api_sngp_mse": ("ch4/approx_pi_sngp_mse", []),
    "api_sngp_modeabc": ("ch4/approx_pi_sngp_modeabc", []),
    "api_bf_mse": ("ch4/approx_pi_bf_mse", []),
    "api_bf_modeabc": ("ch4/approx_pi_bf_modeabc", ["learner.max_iterations=30"]),
    "avi_sngp_mse": ("ch4/approx_vi_sngp_mse", []),
    "avi_bf_mse": ("ch4/approx_vi_bf_mse", []),
}
QUICK = {
    "esrl_sngp_modeabc": ["regressor.generations=50", "regressor.time_budget_s=15"],
    "api_sngp_mse": ["learner.max_iterations=3", "learner.regressor_config.generations=20"],
    "api_sngp_modeabc": ["learner.max_iterations=3", "learner.regressor_config.generations=20"],
    "api_bf_mse": ["learner.max_iterations=20"],
    "api_bf_modeabc": ["learner.max_iterations=5"],
    "avi_sngp_mse": ["learner.max_iterations=5"],
    "avi_bf_mse": ["learner.max_iterations=100"],
}


def compose(overrides: list[str]):
    from hydra import compose as hydra_compose
    from hydra import initialize_config_module
    from hydra.core.global_hydra import GlobalHydra

    from esrl import registry
    from esrl.schema import register_schema

    register_schema()
    registry.load_all_plugins()
    GlobalHydra.instance().clear()
    with initialize_config_module(config_module="esrl.conf", version_base="1.3"):
        return hydra_compose("config", overrides=overrides)


def run_row(name: str, combo: str | None, extra: list[str], out_dir: str, seed: int) -> dict:
    from esrl.pipeline import run

    overrides = ["bench=table4_1/pendulum", "output.log_trajectories=false", "output.progress_bar=false",
                 f"replicate={seed}", f"seed={seed}"]
    if combo:
        overrides.append(f"combo={combo}")
    overrides += extra
    cfg = compose(overrides)
    t0 = time.perf_counter()
    with contextlib.redirect_stdout(io.StringIO()):  # pipeline.run prints its results table
        m = run(cfg, os.path.join(out_dir, name))
    wall = time.perf_counter() - t0
    agg = m.get("aggregate", m)
    li = m.get("learner_info", {})
    return {"name": name, "success": agg.get("success_percent"), "mean": agg.get("mean_return"),
            "median": agg.get("median_return"), "iterations": li.get("iterations"),
            "converged": li.get("converged"), "change": li.get("final_change"),
            "failed": li.get("failed_fits"),
            "learn_s": m["timings"].get("learn_s", 0.0) + m["timings"].get("regress_s", 0.0), "wall_s": wall,
            "overrides": " ".join(overrides[5:])}


def fmt(v, spec):
    return "-" if v is None else format(v, spec)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--rows", nargs="*", default=list(ROWS), choices=list(ROWS))
    ap.add_argument("--quick", action="store_true", help="fewer iterations / generations (smoke test)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", default=None, help="job directories (default: a temporary directory)")
    ap.add_argument("-v", "--verbose", action="store_true", help="log every iteration")
    args = ap.parse_args()
    logging.basicConfig(level=logging.INFO if args.verbose else logging.WARNING,
                        format="%(asctime)s %(name)s %(levelname)s %(message)s")
    print(f"load before: {os.getloadavg()[0]:.2f} {os.getloadavg()[1]:.2f} {os.getloadavg()[2]:.2f}", flush=True)
    out = args.out or tempfile.mkdtemp(prefix="bench_approx_")
    results = []
    t_all = time.perf_counter()
    header = (f"{'row':<20} {'success%':>8} {'mean R':>9} {'median R':>9} {'iters':>6} {'conv':>5} "
              f"{'final dV':>9} {'fails':>5} {'learn s':>8} {'wall s':>7}")
    print(header, flush=True)
    for name in args.rows:
        combo, extra = ROWS[name]
        extra = list(extra) + (QUICK.get(name, []) if args.quick else [])
        r = run_row(name, combo, extra, out, args.seed)
        results.append(r)
        print(f"{r['name']:<20} {fmt(r['success'], '8.1f')} {fmt(r['mean'], '9.2f')} {fmt(r['median'], '9.2f')} "
              f"{fmt(r['iterations'], '6d')} {str(r['converged'] if r['converged'] is not None else '-'):>5} "
              f"{fmt(r['change'], '9.3g')} {fmt(r['failed'], '5d')} {r['learn_s']:8.1f} {r['wall_s']:7.1f}", flush=True)
    print(f"total {time.perf_counter() - t_all:.1f} s; load after: "
          f"{' '.join(f'{x:.2f}' for x in os.getloadavg())}; job dirs under {out}")
    print("overrides per row (after bench=table4_1/pendulum):")
    for r in results:
        print(f"  {r['name']}: {r['overrides']}")


if __name__ == "__main__":
    main()
