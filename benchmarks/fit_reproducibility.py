"""Fit one model several times, at machine loads of your choice, and check that the seed decides it.

    python benchmarks/fit_reproducibility.py OUT_DIR [--runs 3] [--hogs 0,3] [overrides ...]
    python benchmarks/fit_reproducibility.py outputs/repro --hogs 0,3 experiment=table5_7_search \
        replicate=11 output.stage_cache_dir=outputs/stage_cache_s16

Each run is ``python -m esrl <overrides> eval.n_initial_states=1 output.log_trajectories=false``
in OUT_DIR/run<k> (one evaluation state: the fit is what is measured). ``--hogs`` gives, per run
(cycled), how many busy-loop processes share the machine with it, to fit at another load. The
script prints the regression wall time and a hash of model.json for every run, the median wall
time per load, and whether all models are identical byte for byte.
"""
from __future__ import annotations

import argparse
import hashlib
import json
import multiprocessing as mp
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path


def _busy() -> None:
    while True:
        pass


def fit_once(run_dir: Path, overrides: list[str], hogs: int) -> dict:
    procs = [mp.Process(target=_busy, daemon=True) for _ in range(hogs)]
    for p in procs:
        p.start()
    try:
        cmd = [sys.executable, "-m", "esrl", *overrides, "eval.n_initial_states=1",
               "output.log_trajectories=false", f"hydra.run.dir={run_dir}"]
        t0 = time.perf_counter()
        subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL)
        wall = time.perf_counter() - t0
        load = os.getloadavg()[0]
    finally:
        for p in procs:
            p.terminate()
    reg = json.loads((run_dir / "regression.json").read_text())
    digest = hashlib.sha256((run_dir / "model.json").read_bytes()).hexdigest()[:16]
    return {"hogs": hogs, "regress_s": reg["runtime_s"], "run_s": wall, "load_1min": load,
            "fitness": reg["fitness"], "horizon": reg.get("horizon"), "model_sha256": digest}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("out", type=Path)
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--hogs", default="0", help="busy processes per run, comma-separated, cycled")
    ap.add_argument("overrides", nargs="*")
    a = ap.parse_intermixed_args()
    hogs = [int(h) for h in a.hogs.split(",")]
    if a.runs < 1 or any(h < 0 for h in hogs):
        ap.error(f"--runs {a.runs} / --hogs {a.hogs} invalid: need runs >= 1 and hogs >= 0")
    rows = []
    for k in range(a.runs):
        row = fit_once(a.out / f"run{k}", a.overrides, hogs[k % len(hogs)])
        rows.append(row)
        print(json.dumps(row), flush=True)
    for h in sorted(set(r["hogs"] for r in rows)):
        t = [r["regress_s"] for r in rows if r["hogs"] == h]
        print(f"{h} busy processes: median fit {statistics.median(t):.1f} s over {len(t)} runs")
    same = len({r["model_sha256"] for r in rows}) == 1
    print("models identical:", same)
    (a.out / "summary.json").write_text(json.dumps({"runs": rows, "identical": same}, indent=1))
    sys.exit(0 if same else 1)


if __name__ == "__main__":
    main()
