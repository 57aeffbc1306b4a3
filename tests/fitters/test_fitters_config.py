"""Every fitter is registered, builds from defaults, and bad configs raise ConfigError naming the value."""
import pytest

from esrl import registry
from esrl.registry import ConfigError

FITTERS = ["mse", "modea", "modeab", "modeabc", "proxy", "gproxy", "horizon"]


def test_all_registered_with_defaults():
    assert set(FITTERS) <= set(registry.available("fitter"))
    for name in FITTERS:
        f = registry.make("fitter", name)
        assert f.plugin_name == name and isinstance(f.needs, tuple)
    c = registry.build_config("fitter", "modeabc")
    assert (c.w1, c.w2, c.w3, c.omega, c.support, c.normalize) == (1.0, 10.0, 100.0, -0.001, "current", True)
    assert registry.build_config("fitter", "modeab").omega == -0.001
    assert registry.build_config("fitter", "gproxy").epsilon == -0.001
    assert registry.build_config("fitter", "horizon").base == "modeabc"


@pytest.mark.parametrize("name,over,words", [
    ("modeabc", {"w1": 20.0}, ["w1 = 20.0", "w2 = 10.0"]),
    ("modeabc", {"w2": 200.0}, ["w2 = 200.0", "w3 = 100.0"]),
    ("modeabc", {"omega": 0.0}, ["omega = 0.0", "omega < 0"]),
    ("modeab", {"omega": 0.1}, ["omega = 0.1"]),
    ("modeab", {"support": "grid"}, ["'grid'", "current, support"]),
    ("modea", {"zero_reward": -1.0}, ["zero_reward = -1.0"]),
    ("mse", {"target": "q"}, ["'q'", "value, bellman"]),
    ("mse", {"lasso_alpha": -0.5}, ["lasso_alpha = -0.5"]),
    ("proxy", {"dist_reference": "x"}, ["'x'", "true_best"]),
    ("gproxy", {"epsilon": 0.001}, ["epsilon = 0.001"]),
    ("modeabc", {"iteration_limit": 0}, ["iteration_limit = 0", "integer >= 1", "null"]),
    ("gproxy", {"iteration_limit": -5}, ["iteration_limit = -5", "integer >= 1"]),
    ("horizon", {"base": "nope"}, ["'nope'", "modeabc"]),
    ("horizon", {"base": "horizon"}, ["'horizon'"]),
    ("horizon", {"rule": "mean"}, ["'mean'", "max, min"]),
    ("horizon", {"base_config": {"omega": 1.0}}, ["omega = 1.0"]),
])
def test_bad_configs(name, over, words):
    with pytest.raises(ConfigError) as e:
        registry.make("fitter", name, **over)
    for w in words:
        assert w in str(e.value)
