"""eval.success_dims: the per-run override of the env's success dims, checked before any work."""
import numpy as np
import pytest
from hydra import compose, initialize_config_module
from hydra.core.global_hydra import GlobalHydra

import esrl
from esrl.schema import register_schema
from esrl.evaluation import metrics as M
from esrl.pipeline import prepare
from esrl.registry import ConfigError


def _prepare(*overrides):
    GlobalHydra.instance().clear()
    register_schema()
    esrl.registry.load_all_plugins()
    with initialize_config_module(config_module="esrl.conf", version_base="1.3"):
        cfg = compose("config", overrides=list(overrides))
    return prepare(cfg)


def test_env_default_and_override():
    assert _prepare("env=drone", "eval.t_sim=1").env.success_dims == (0, 1, 2)
    p = _prepare("env=drone", "eval.t_sim=1", "eval.success_dims=[0,1,2,6,7,8]")
    assert p.env.success_dims == (0, 1, 2, 6, 7, 8)
    # the override decides the test: a strike at [1, 1, 0] with 1 m/s down in the body frame
    s = np.tile(np.r_[1.0, 1.0, 0.0, np.zeros(5), 1.0, np.zeros(3)], (25, 1))
    assert M.success(p.env, s) is False
    assert _prepare("eval.t_sim=1").env.success_dims == ()  # the pendulum: every dim


def test_out_of_range_dim_is_refused():
    with pytest.raises(ConfigError, match=r"eval.success_dims = \[0, 12\] is invalid for env=drone.*< 12"):
        _prepare("env=drone", "eval.t_sim=1", "eval.success_dims=[0,12]")
