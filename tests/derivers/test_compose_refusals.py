"""Issue 4: a deriver that cannot work with the V model the run will produce is refused when the
config is composed (``esrl.pipeline.prepare``), before any learning or regression, with a message
naming the deriver and what it needs. The final model is the regressor's (plus what the fitter
attaches, e.g. fitter=proxy's coverage flags) when a fit is run, else the learner's."""
import pytest
from hydra import compose, initialize_config_module
from hydra.core.global_hydra import GlobalHydra

import esrl
from esrl.pipeline import prepare
from esrl.registry import ConfigError
from esrl.schema import register_schema


def _prepare(*overrides):
    GlobalHydra.instance().clear()
    register_schema()
    esrl.registry.load_all_plugins()
    try:
        with initialize_config_module(config_module="esrl.conf", version_base="1.3"):
            cfg = compose("config", overrides=list(overrides) + ["eval.t_sim=1"])
        return prepare(cfg)
    finally:
        GlobalHydra.instance().clear()


@pytest.mark.parametrize("overrides,match", [
    # Hybrid needs the coverage flags, which only fitter=proxy attaches
    (["learner=fuzzy_vi", "fitter=mse", "deriver=hybrid"], r"deriver=hybrid needs a V model with coverage.*fitter=proxy"),
    (["learner=fuzzy_vi", "fitter=mse", "deriver=hybridgrid"], r"deriver=hybridgrid needs a V model with coverage"),
    (["learner=fuzzy_vi", "regressor=fuzzy_bf", "fitter=mse", "deriver=hybrid"], r"deriver=hybrid needs .*coverage"),
    (["learner=trajopt", "deriver=hybrid"], r"deriver=hybrid needs .*coverage"),
    # ... and the numeric V of the learner for its RHS fallback: trajopt learns none
    (["learner=trajopt", "fitter=proxy", "deriver=hybridgrid"], r"deriver=hybridgrid needs the numeric V.*learner=trajopt"),
    # fuzzy_baseline runs no regression: it needs the learner's V
    (["learner=trajopt", "deriver=fuzzy_baseline"], r"deriver=fuzzy_baseline needs a V model \(it uses the learned V as it is.*learner=trajopt produces none"),
    # the discrete action set U comes with the learned V; trajopt has none
    (["learner=trajopt", "deriver=baseline"], r"deriver=baseline needs the action set U.*deriver.actions"),
    (["learner=trajopt", "deriver=raw"], r"deriver=raw needs the action set U.*deriver.actions"),
])
def test_refused_at_compose(overrides, match):
    with pytest.raises(ConfigError, match=match):
        _prepare(*overrides)


@pytest.mark.parametrize("overrides", [
    ["learner=fuzzy_vi", "fitter=proxy", "sr_data.next_all=true", "deriver=hybrid"],
    ["learner=fuzzy_vi", "fitter=proxy", "sr_data.next_all=true", "deriver=hybridgrid"],
    ["learner=fuzzy_vi", "~regressor", "~fitter", "deriver=qspd"],  # the fuzzy V has a gradient
    ["learner=fuzzy_vi", "regressor=fuzzy_bf", "fitter=mse", "deriver=rspd"],
    ["learner=fuzzy_vi", "fitter=mse", "deriver=fuzzy_baseline"],  # uses the learner's V, no fit
    ["learner=trajopt", "deriver=baseline", "deriver.actions=[[-2.0,0.0,2.0]]"],
    ["learner=trajopt", "deriver=qspd"],
    ["learner=trajopt", "deriver=cheby"],
])
def test_accepted_at_compose(overrides):
    name = next(o.split("=")[1] for o in overrides if o.startswith("deriver="))
    assert _prepare(*overrides).deriver.plugin_name == name


def test_regressor_capabilities_decide(monkeypatch):
    """With a fit, the regressor's model kind decides: a value-only one is refused for QSPD."""
    from esrl.models.symbolic import SymbolicV
    from esrl.regressors.fuzzy_bf import FuzzyBFRegressor, FuzzyBFV
    from esrl.regressors.sngp.plugin import SNGPRegressor

    assert SNGPRegressor.model_capabilities == SymbolicV.capabilities
    assert FuzzyBFRegressor.model_capabilities == FuzzyBFV.capabilities
    monkeypatch.setattr(SNGPRegressor, "model_capabilities", frozenset({"value"}))
    with pytest.raises(ConfigError, match=r"deriver=qspd needs a V model with grad.*regressor=sngp"):
        _prepare("learner=fuzzy_vi", "fitter=mse", "deriver=qspd")
    _prepare("learner=fuzzy_vi", "fitter=mse", "deriver=grid")  # value is enough there
