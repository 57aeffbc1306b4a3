"""Session 8 robustness audit (issue 5): in-process runs of the pipeline on tiny settings.

Each test here failed before its fix (see docs/session8/robustness_audit.md)."""
import numpy as np
import pytest
from hydra import compose, initialize_config_module
from hydra.core.global_hydra import GlobalHydra

import esrl
from esrl import pipeline
from esrl.evaluation import metrics as M
from esrl.io.mcap_log import read_trajectories
from esrl.registry import ConfigError
from esrl.schema import register_schema

from classic_cli import classic

FAST = ["eval.n_initial_states=4", "eval.t_sim=0.5", "learner.counts=[11,11]", "output.progress_bar=false"]


def _cfg(*overrides, quick=True):
    GlobalHydra.instance().clear()
    register_schema()
    esrl.registry.load_all_plugins()
    with initialize_config_module(config_module="esrl.conf", version_base="1.3"):
        return compose("config", overrides=classic(list(overrides)) if quick else list(overrides))


def test_logged_episode_success_uses_the_runs_success_test(tmp_path):
    # 0.1 s = 10 steps: fewer than the default window of 25 states, so the default test says
    # "not successful" for every episode; the run's test (last 5 states, 99 % band) says
    # successful for every one. The MCAP summaries must carry the run's verdict.
    cfg = _cfg(*FAST, "eval.t_sim=0.1", "eval.success_steps=5", "eval.success_band=0.99")
    m = pipeline.run(cfg, tmp_path)
    trajs = read_trajectories(tmp_path / "trajectories.mcap")
    # independent check: every state of a 99 % band around the goal is inside the box anyway
    assert m["per_trajectory"]["success"] == [True] * 4
    assert [t.summary["success"] for t in trajs] == m["per_trajectory"]["success"]


def test_interrupt_during_simulation_keeps_model_and_finished_episodes(tmp_path, monkeypatch):
    # Ctrl-C in the second of two batches: the model file and the first batch's complete
    # episodes stay, the interrupted batch is logged as incomplete, the MCAP file is readable
    cfg = _cfg(*FAST, "eval.batch_size=2")
    from esrl.derivers.baseline import BaselineDeriver

    calls = {"n": 0}
    act = BaselineDeriver.act

    def interrupted_act(self, x):
        calls["n"] += 1
        if calls["n"] == 50 + 10:  # batch 1 has 50 steps; stop 10 steps into batch 2
            raise KeyboardInterrupt
        return act(self, x)

    monkeypatch.setattr(BaselineDeriver, "act", interrupted_act)
    with pytest.raises(KeyboardInterrupt):
        pipeline.run(cfg, tmp_path)
    assert (tmp_path / "fuzzy_v.npz").exists()
    assert not (tmp_path / "metrics.json").exists()
    trajs = read_trajectories(tmp_path / "trajectories.mcap")  # strict: the file was finished
    done = [t for t in trajs if t.summary is not None]
    partial = [t for t in trajs if t.summary is None]
    assert [t.episode for t in done] == [0, 1] and [len(t.rewards) for t in done] == [50, 50]
    assert [t.episode for t in partial] == [2, 3] and [len(t.rewards) for t in partial] == [9, 9]
