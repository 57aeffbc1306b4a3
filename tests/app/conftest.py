import os
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(REPO / "tests"))
from classic_cli import classic  # noqa: E402  tests/classic_cli.py: the quick fuzzy V-iteration pipeline

# Small, fast settings for end-to-end runs of the Hydra app.
FAST = ["eval.n_initial_states=4", "eval.t_sim=0.5", "learner.counts=[11,11]"]


def run_esrl(args, cwd, env=None, python=sys.executable, timeout=300):
    e = dict(os.environ)
    e.update(env or {})
    e.setdefault("ESRL_PROGRESS_BAR", "0")
    return subprocess.run([python, "-m", "esrl", *classic(args)], cwd=cwd, env=e, capture_output=True,
                          text=True, timeout=timeout)


@pytest.fixture
def esrl_cli(tmp_path):
    def call(*args, env=None, python=sys.executable):
        flags = [a for a in args if a.startswith("-")]
        rest = [a for a in args if not a.startswith("-")]
        return run_esrl([*flags, f"hydra.run.dir={tmp_path}/run", f"hydra.sweep.dir={tmp_path}/multi", *rest],
                        cwd=tmp_path, env=env, python=python)
    call.tmp = tmp_path
    return call
