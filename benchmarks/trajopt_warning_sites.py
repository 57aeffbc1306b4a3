"""Where numpy RuntimeWarnings come from while the drone's trajectory optimiser runs.

    python benchmarks/trajopt_warning_sites.py

Solves the two hardest initial states of the Table 5.7 data set (both fail; session 14) with the
sampler's preset and prints every distinct esrl call stack that raised a RuntimeWarning (overflow,
invalid value), then the statuses. Session 13's code printed 53 sites, nearly all in the iLQR
line search; with the expected overflows of rejected trial steps silenced, none.
"""
from __future__ import annotations

import traceback
import warnings

import numpy as np
from hydra import compose, initialize_config_module

import esrl.registry
from esrl import pipeline
from esrl.schema import register_schema
from esrl.trajopt.horizon import optimize

HARD_STATES = np.array([
    [-0.28043, -0.74743, 0.02905, 0.9014, -0.89107, -0.06238, 1.98336, -1.94184, -0.27994, -0.97224, 0.67491, -0.80651],
    [0.86778, -0.45664, 0.27907, -0.63383, 0.18876, -0.41988, -0.76571, -1.64609, 1.31705, 1.29292, -1.13759, 0.91039]])


def main() -> None:
    seen: set = set()

    def show(message, category, filename, lineno, file=None, line=None):
        stack = [f"{f.filename.split('esrl/', 1)[-1]}:{f.lineno} {f.name}" for f in traceback.extract_stack()[:-1]
                 if "/esrl/" in f.filename and "benchmarks" not in f.filename]
        if tuple(stack) not in seen:
            seen.add(tuple(stack))
            print(f"{category.__name__}: {message}\n    " + " <- ".join(reversed(stack)), flush=True)

    warnings.showwarning = show
    warnings.simplefilter("always", RuntimeWarning)
    register_schema()
    esrl.registry.load_all_plugins()
    with initialize_config_module(config_module="esrl.conf", version_base="1.3"):
        cfg = compose("config", overrides=["experiment=table5_7_rollout", "replicate=0"])
    p = pipeline.prepare(cfg)
    res = optimize(p.env, HARD_STATES, p.learner.trajopt_config(p.env), np.random.default_rng(0), horizon=300,
                   search=False)
    print("statuses:", [t.status for t in res], f"- RuntimeWarnings from {len(seen)} call sites")


if __name__ == "__main__":
    main()
