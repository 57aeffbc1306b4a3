"""The horizon handed from the fitted model to RSPD (ESRL, section 5.4)."""
import esrl
from esrl.pipeline import model_horizon


def test_model_horizon_is_raised_to_the_floor_only():
    cfg = esrl.make("deriver", "rspd", min_model_horizon=10, horizon=4).config
    assert model_horizon(cfg, 3) == 10      # estimated H below the floor: raised
    assert model_horizon(cfg, 17) == 17     # above it: kept (the thesis' H of 17-18)
    thesis = esrl.make("deriver", "rspd", min_model_horizon=1).config
    assert model_horizon(thesis, 3) == 3    # floor 1: the thesis' rule, H as estimated
    assert model_horizon(thesis, 0) == 1    # never below one step


def test_bad_floor_is_refused():
    import pytest

    from esrl.registry import ConfigError

    with pytest.raises(ConfigError, match="min_model_horizon = 0"):
        esrl.make("deriver", "rspd", min_model_horizon=0)
