"""Compute a run's reference returns R_t^o into the stage cache, in a process of their own.

    python benchmarks/precompute_references.py experiment=table5_7 replicate=0

The overrides are those of the run (or sweep) that will use them; the config must set
``output.stage_cache_dir`` (the table5_x experiments do). The reference stage depends only on
the env, the trajectory optimiser's settings and the evaluation initial states, so started beside
a sweep's first job it runs on the second core while that job samples its data set, and every
job of the sweep then finds R_t^o in the cache (the drone's take about 20 minutes).
"""
from __future__ import annotations

import logging
import sys

from hydra import compose, initialize_config_module

import esrl.registry
from esrl import pipeline
from esrl.schema import register_schema


def main(overrides: list[str]) -> None:
    logging.basicConfig(level=logging.INFO, format="[%(asctime)s][%(name)s] %(message)s")
    register_schema()
    esrl.registry.load_all_plugins()  # the plugins' config groups, as python -m esrl does
    with initialize_config_module(config_module="esrl.conf", version_base="1.3"):
        cfg = compose("config", overrides=overrides)
    if not cfg.output.get("stage_cache_dir"):
        sys.exit("output.stage_cache_dir is not set: the references would be computed and thrown away")
    if not cfg.eval.optimality:
        sys.exit("eval.optimality is false: this run uses no reference returns")
    p = pipeline.prepare(cfg)
    timings: dict[str, float] = {}
    returns, statuses = pipeline.reference_stage(cfg, p, timings)
    ok = sum(s == "ok" for s in statuses)
    print(f"{ok}/{len(statuses)} references ok, {timings['reference_s']:.1f} s wall, "
          f"{timings['reference_cpu_s']:.1f} s CPU")


if __name__ == "__main__":
    main(sys.argv[1:])
