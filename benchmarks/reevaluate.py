"""Evaluate the saved models of finished runs again with other settings, without refitting.

    python benchmarks/reevaluate.py RUN_OR_SWEEP_DIR OUT_DIR [dotlist overrides ...]
    python benchmarks/reevaluate.py outputs/multirun/table5_3_s4 outputs/multirun/table5_3_s4_rk4 deriver.model=rk4

Every job directory under RUN_OR_SWEEP_DIR (one with .hydra/config.yaml, model.json and
metrics.json) is evaluated again: its config with the overrides applied, its saved symbolic V
(loaded as data), the horizon H its fit estimated (ESRL), the same initial states, and the
reference returns R_t^o of its own metrics.json (the same trajectory optimisation for every
setting). OUT_DIR/<job>/ gets metrics.json (the original with the new evaluation) and
.hydra/config.yaml (the config with the overrides), so ``python -m esrl.report OUT_DIR`` builds
the tables. With the same settings the numbers equal the original run's (same seed, same result).
A run whose evaluation never finished (model.json but no metrics.json) is evaluated with
``--references OTHER_JOB``: the reference returns R_t^o of another finished run on the same env and
evaluation states (checked: the same env and eval settings in both configs).
A key missing from an older run's config takes today's default: runs saved before RSPD's
``path_weight`` existed (session 4 and earlier) need ``deriver.path_weight=0`` to be reproduced.
"""
from __future__ import annotations

import argparse
import json
import math
import time
from pathlib import Path

import numpy as np
from omegaconf import OmegaConf

from esrl import pipeline
from esrl.evaluation.metrics import summarize
from esrl.evaluation.simulate import simulate
from esrl.io.atomic import read_json, write_json_atomic
from esrl.models.serialization import load_symbolic_v


def job_dirs(root: Path, need_metrics: bool = True) -> list[Path]:
    found = [p.parent.parent for p in root.rglob(".hydra/config.yaml")]
    jobs = [j for j in found if (j / "model.json").exists() and (not need_metrics or (j / "metrics.json").exists())]
    return sorted(jobs, key=lambda j: (len(j.parts), j.name.zfill(6), str(j)))


def reference_of(metrics: dict) -> np.ndarray | None:
    """R_t^o from the run's own per-trajectory numbers (NaN where it failed): ``reference_return``,
    or for older runs R_t O_t / 100 (which loses R_t^o where R_t = 0)."""
    per = metrics.get("per_trajectory", {})
    if per.get("reference_return") is not None:
        return np.asarray([math.nan if r is None else float(r) for r in per["reference_return"]])
    if per.get("optimality_percent") is None:
        return None
    R = np.asarray([float(r) for r in per["return"]])
    O = np.asarray([math.nan if o is None else float(o) for o in per["optimality_percent"]])
    with np.errstate(invalid="ignore"):  # R = 0, O = inf: R^o unknown (NaN)
        return R * O / 100.0


def borrowed_metrics(job: Path, cfg, ref_job: Path) -> dict:
    """The metrics of ``ref_job`` for ``job`` (evaluated with ``cfg``, its config with the
    overrides): only its per-trajectory reference returns and statuses are used, so the two must
    share the env and the evaluation states."""
    b = OmegaConf.load(ref_job / ".hydra/config.yaml")
    for key in ("env", "eval"):
        if OmegaConf.to_container(cfg[key], resolve=True) != OmegaConf.to_container(b[key], resolve=True):
            raise SystemExit(f"--references {ref_job}: its {key} config differs from {job}'s (with the overrides), "
                             f"so its reference returns are not for the same evaluation states")
    ref = read_json(ref_job / "metrics.json")
    per = ref.get("per_trajectory", {})
    return {"per_trajectory": {k: per[k] for k in ("reference_return", "reference_status", "return",
                                                   "optimality_percent") if k in per},
            "aggregate": {k: v for k, v in ref.get("aggregate", {}).items() if k == "n_reference_failed"},
            "references_from": str(ref_job)}


def reevaluate(job: Path, out: Path, overrides: list[str], ref_job: Path | None = None) -> dict:
    cfg = OmegaConf.merge(OmegaConf.load(job / ".hydra/config.yaml"), OmegaConf.from_dotlist(overrides))
    p = pipeline.prepare(cfg)  # config errors surface here, before any simulation
    original = read_json(job / "metrics.json") if (job / "metrics.json").exists() else None
    if ref_job is not None:  # the given references win over the run's own
        borrowed = borrowed_metrics(job, cfg, ref_job)
        original = borrowed if original is None else {**original, **borrowed}
    elif original is None:
        raise SystemExit(f"{job} has no metrics.json (an unfinished run): pass --references OTHER_JOB")
    ref = reference_of(original)
    if ref is not None and len(ref) != len(p.x0):  # checked before the (long) simulation
        raise SystemExit(f"{job} has {len(ref)} reference returns for {len(p.x0)} evaluation states (e.g. a run "
                         f"with eval.n_initial_states={len(ref)}): pass --references a finished run with these states")
    model = load_symbolic_v(job / "model.json")
    if not original.get("regression") and (job / "regression.json").exists():  # an unfinished run's fit details
        original["regression"] = read_json(job / "regression.json")
    horizon = (original.get("regression") or {}).get("horizon")
    pipeline.use_model_horizon(p.deriver.config, horizon)
    p.deriver.bind(p.env, model)
    t0 = time.perf_counter()
    sim = simulate(p.env, p.deriver, p.x0, p.n_steps, value_fn=model.value, batch_size=p.eval.batch_size)
    elapsed = time.perf_counter() - t0
    metrics = summarize(p.env, sim.states, sim.rewards, runtimes=sim.runtimes,
                        reference_returns=ref, window=p.eval.success_steps,
                        band=p.eval.success_band)
    for key in ("reference_status", "reference_return"):  # the same references as the original run
        if key in original.get("per_trajectory", {}):
            metrics["per_trajectory"][key] = original["per_trajectory"][key]
    if "n_reference_failed" in original.get("aggregate", {}):
        metrics["aggregate"]["n_reference_failed"] = original["aggregate"]["n_reference_failed"]
    result = {**original, **metrics, "reevaluated_from": str(job), "overrides": overrides,
              "timings": {**original.get("timings", {}), "simulate_s": elapsed}}
    (out / ".hydra").mkdir(parents=True, exist_ok=True)
    (out / ".hydra" / "config.yaml").write_text(OmegaConf.to_yaml(cfg), encoding="utf-8")
    write_json_atomic(out / "metrics.json", result)
    return result


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("runs", type=Path, help="a run directory or a sweep directory of runs")
    ap.add_argument("out", type=Path, help="where the re-evaluated runs go (one sub-directory a job)")
    ap.add_argument("overrides", nargs="*", help="dotlist overrides, e.g. deriver.model=rk4")
    ap.add_argument("--references", type=Path, default=None,
                    help="a finished run (the same env and evaluation states) whose reference returns are used: "
                         "for runs without metrics.json, or evaluated on other states than their own")
    a = ap.parse_args()
    jobs = job_dirs(a.runs, need_metrics=a.references is None)
    if not jobs:
        raise SystemExit(f"no finished runs (.hydra/config.yaml + model.json + metrics.json) under {a.runs}")
    if a.out.resolve() == a.runs.resolve():
        raise SystemExit("OUT must differ from the runs' directory (the original metrics are kept)")
    for job in jobs:
        rel = job.relative_to(a.runs) if job != a.runs else Path(job.name)
        r = reevaluate(job, a.out / rel, a.overrides, a.references)
        g = r["aggregate"]
        print(f"{rel}: S {g['success_percent']:.1f} %, median R {g['median_return']:.2f}, "
              f"mean/median O {g['mean_optimality_percent']} / {g['median_optimality_percent']}, "
              f"{r['timings']['simulate_s']:.1f} s", flush=True)


if __name__ == "__main__":
    main()
