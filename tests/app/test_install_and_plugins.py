"""Installs: a regular (wheel) install finds conf/, and a third-party plugin package works end to end.

A fresh virtual environment gets the dependencies of the test environment through a .pth file
(nothing is downloaded), then esrl (regular, non-editable install from this repository) and the
example plugin package in plugins/esrl-cartpole.
"""
import json
import os
import site
import subprocess
import sys
import textwrap
import venv

import pytest

from conftest import REPO, classic, run_esrl


@pytest.fixture(scope="module")
def fresh_venv(tmp_path_factory):
    root = tmp_path_factory.mktemp("venv")
    venv.EnvBuilder(with_pip=True).create(root)
    py = root / "bin" / "python"
    purelib = subprocess.check_output([py, "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
                                      text=True).strip()
    # Dependencies come from this interpreter's site-packages (which holds esrl only as an
    # editable hook, not processed here: .pth files of an added path are not read).
    deps = [p for p in site.getsitepackages() if p.endswith("site-packages")]
    with open(os.path.join(purelib, "_esrl_test_deps.pth"), "w") as f:
        f.write("\n".join(deps) + "\n")
    pip = [str(py), "-m", "pip", "install", "--quiet", "--no-deps", "--no-build-isolation", "--no-index"]
    subprocess.run([*pip, str(REPO)], check=True, cwd=root, capture_output=True)
    subprocess.run([*pip, str(REPO / "plugins" / "esrl-cartpole")], check=True, cwd=root, capture_output=True)
    return py


def test_regular_install_finds_configs_and_plugin(fresh_venv, tmp_path):
    where = subprocess.check_output([fresh_venv, "-c", "import esrl; print(esrl.__file__)"], text=True, cwd=tmp_path)
    assert str(REPO) not in where  # the installed copy, not the checkout
    res = run_esrl(["env=cartpole", "learner.counts=[5,5,9,9]", "learner.actions=[[-10,0,10]]",
                    "eval.n_initial_states=3", "eval.t_sim=0.6", f"hydra.run.dir={tmp_path}/run"],
                   cwd=tmp_path, python=str(fresh_venv))
    assert res.returncode == 0, res.stderr
    m = json.loads((tmp_path / "run" / "metrics.json").read_text())
    assert m["env"] == "cartpole" and m["aggregate"]["n_trajectories"] == 3
    assert all(s == 30 for s in m["per_trajectory"]["steps"])  # 0.6 s / dt 0.02 s
    help_text = run_esrl(["--help"], cwd=tmp_path, python=str(fresh_venv)).stdout
    assert "cartpole" in help_text


def test_autoload_can_be_disabled(fresh_venv, tmp_path):
    res = run_esrl(["env=cartpole", f"hydra.run.dir={tmp_path}/run"], cwd=tmp_path, python=str(fresh_venv),
                   env={"ESRL_DISABLE_PLUGIN_AUTOLOAD": "1"})
    assert res.returncode != 0
    assert "Could not find 'env/cartpole'" in res.stderr


def test_broken_plugin_warns_and_app_still_runs(tmp_path):
    # A distribution whose esrl.plugins entry point raises on import.
    dist = tmp_path / "broken_plugin-0.1.dist-info"
    dist.mkdir()
    (dist / "METADATA").write_text("Metadata-Version: 2.1\nName: broken-plugin\nVersion: 0.1\n")
    (dist / "entry_points.txt").write_text("[esrl.plugins]\nbroken = esrl_broken_plugin_mod\n")
    (tmp_path / "esrl_broken_plugin_mod.py").write_text("raise RuntimeError('boom at import')\n")
    env = {"PYTHONPATH": str(tmp_path) + os.pathsep + os.environ.get("PYTHONPATH", "")}
    res = run_esrl(["eval.n_initial_states=2", "eval.t_sim=0.3", "learner.counts=[7,7]",
                    f"hydra.run.dir={tmp_path}/run"], cwd=tmp_path, env=env)
    assert res.returncode == 0, res.stderr
    assert "esrl plugin 'broken'" in res.stderr and "boom at import" in res.stderr
    assert (tmp_path / "run" / "metrics.json").exists()


def test_python_api_make_matches_hydra_composition():
    import esrl
    from hydra import compose, initialize_config_module

    from esrl.registry import make_from_config
    from esrl.schema import register_schema

    register_schema()
    esrl.registry.load_all_plugins()
    with initialize_config_module(config_module="esrl.conf", version_base="1.3"):
        cfg = compose("config", overrides=classic(["env=magman", "env.n_coils=3", "env.dt=0.01"]))
    via_hydra = make_from_config("env", cfg.env)
    via_api = esrl.make("env", "magman", n_coils=3, dt=0.01)
    assert via_hydra.config == via_api.config
    assert {"pendulum", "double_pendulum", "magman", "drone"} <= set(esrl.available("env"))
