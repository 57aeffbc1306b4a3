"""Scale-out launchers (docs/scaleout.md): hydra-ray-launcher on a local Ray instance, and the
composition of the SLURM example config.

The Ray test runs a 2-job multirun with the basic launcher and with ``hydra/launcher=ray_local``
and checks that every job writes the same metrics.json (timings aside) into its own job dir, and
that the sweep index finds them. It starts a real Ray instance (loopback only, no dashboard,
2 CPUs), about 20 s. The ``ray`` and ``slurm`` extras are part of ``.[test]``, so CI runs both;
they are skipped only where the packages are not installed.
"""
from __future__ import annotations

import importlib.util
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

HAVE_RAY = importlib.util.find_spec("ray") is not None and \
    importlib.util.find_spec("hydra_plugins.hydra_ray_launcher") is not None
HAVE_SUBMITIT = importlib.util.find_spec("hydra_plugins.hydra_submitit_launcher") is not None
needs_ray = pytest.mark.skipif(not HAVE_RAY, reason="ray / hydra-ray-launcher not installed "
                               "(pip install -e '.[ray]'; part of '.[test]')")
needs_submitit = pytest.mark.skipif(not HAVE_SUBMITIT, reason="hydra-submitit-launcher not installed "
                                    "(pip install -e '.[slurm]'; part of '.[test]')")

SWEEP = ["seed=0,1", "eval.n_initial_states=3", "eval.t_sim=0.5"]
# Plain ray.init settings of conf/hydra/launcher/ray_local.yaml.
RAY_LOCAL_INIT = {"address": None, "num_cpus": 2, "include_dashboard": False,
                  "_node_ip_address": "127.0.0.1", "object_store_memory": 78643200}


def _esrl(args, cwd, timeout=300):
    env = dict(os.environ)
    env.pop("RAY_ADDRESS", None)  # never join a cluster that happens to be configured here
    env.update(ESRL_PROGRESS_BAR="0", RAY_USAGE_STATS_ENABLED="0", RAY_DEDUP_LOGS="0")
    from classic_cli import classic

    return subprocess.run([sys.executable, "-m", "esrl", *classic(args)], cwd=cwd, env=env, capture_output=True,
                          text=True, timeout=timeout)


def _launcher_cfg(*overrides):
    """hydra.launcher as ``python -m esrl <overrides>`` composes it (Hydra's compose API; nothing runs)."""
    from hydra import compose, initialize_config_module
    from omegaconf import OmegaConf

    from esrl import registry
    from esrl.schema import register_schema

    register_schema()
    registry.load_all_plugins()
    with initialize_config_module(config_module="esrl.conf", version_base="1.3"):
        cfg = compose("config", overrides=list(overrides), return_hydra_config=True)
    return OmegaConf.to_container(cfg.hydra.launcher, resolve=False)


def _comparable(m):
    """metrics.json without wall-clock times."""
    if isinstance(m, dict):
        return {k: _comparable(v) for k, v in m.items()
                if k != "timings" and not k.endswith("_s") and "time" not in k}
    if isinstance(m, list):
        return [_comparable(v) for v in m]
    return m


@needs_ray
def test_ray_local_config_is_the_ray_plugin_with_local_settings():
    local = _launcher_cfg("hydra/launcher=ray_local")
    assert local["_target_"] == "hydra_plugins.hydra_ray_launcher.ray_launcher.RayLauncher"
    assert local["ray"]["init"] == RAY_LOCAL_INIT
    assert local["ray"]["remote"] == {"num_cpus": 1}
    # the same as the plugin's own hydra/launcher=ray with these settings on the command line
    plain = _launcher_cfg("hydra/launcher=ray", *[f"++hydra.launcher.ray.init.{k}={'null' if v is None else v}"
                                                for k, v in RAY_LOCAL_INIT.items()],
                          "++hydra.launcher.ray.remote.num_cpus=1")
    assert plain == local


@needs_ray
@pytest.mark.slow
def test_ray_launcher_jobs_match_basic_launcher(tmp_path):
    basic = _esrl(["-m", *SWEEP, f"hydra.sweep.dir={tmp_path}/basic"], cwd=tmp_path)
    assert basic.returncode == 0, basic.stderr[-3000:]
    # A relative sweep dir: Ray's workers must write into the driver's one, as the basic launcher.
    ray = _esrl(["-m", "hydra/launcher=ray_local", *SWEEP, "hydra.sweep.dir=ray_sweep"], cwd=tmp_path)
    out = ray.stdout + ray.stderr
    assert ray.returncode == 0, out[-5000:]
    assert "Ray Launcher is launching 2 jobs" in out and "Started a local Ray instance" in out, out[-3000:]
    for job in ("0", "1"):
        mb = json.loads((tmp_path / "basic" / job / "metrics.json").read_text())
        mr = json.loads((tmp_path / "ray_sweep" / job / "metrics.json").read_text())
        assert mr["status"] == "ok" and mr["seed"] == int(job)
        assert _comparable(mr) == _comparable(mb)
        assert (tmp_path / "ray_sweep" / job / ".hydra" / "overrides.yaml").exists()
        assert (tmp_path / "ray_sweep" / job / "trajectories.mcap").exists()
    index = json.loads((tmp_path / "ray_sweep" / "sweep_index.json").read_text())
    assert [(r["job"], r["status"], r["seed"]) for r in index] == [("0", "ok", 0), ("1", "ok", 1)]


@needs_submitit
def test_submitit_slurm_configs_compose():
    plugin = _launcher_cfg("hydra/launcher=submitit_slurm")
    assert plugin["_target_"] == "hydra_plugins.hydra_submitit_launcher.submitit_launcher.SlurmLauncher"
    example = _launcher_cfg("hydra/launcher=slurm_example", "hydra.launcher.partition=long",
                            "hydra.launcher.timeout_min=240")
    assert example["_target_"] == plugin["_target_"]
    assert example["partition"] == "long" and example["timeout_min"] == 240
    assert example["cpus_per_task"] == 4 and example["mem_gb"] == 8
    assert set(example) == set(plugin)  # only the plugin's own keys: nothing the launcher would refuse
    assert example["submitit_folder"] == "${hydra.sweep.dir}/.submitit/%j"
