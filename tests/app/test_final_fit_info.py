"""pipeline.final_fit_info: the chosen model's fit details (the horizon H handed to RSPD) survive a
final LP solve that fails once (HiGHS time limit on a cold solve), and a lasting failure is loud."""
import logging
from types import SimpleNamespace

import numpy as np

from esrl import pipeline
from esrl.fitters.base import FitResult


class FlakyFitter:
    """Fails its first ``fails`` fits (like a cold LP past its time limit), then reports H = 7."""
    needs = ("current",)

    def __init__(self, fails):
        self.fails, self.calls = fails, 0

    def bind(self, data):
        pass

    def fit(self, feats):
        self.calls += 1
        if self.calls <= self.fails:
            return FitResult(coef=None, fitness=float("inf"), feasible=False, reason="LP solve failed: time limit",
                             info={})
        return FitResult(coef=np.zeros(2), fitness=3.0, feasible=True, reason="", info={"horizon": 7, "objective": 1.5})


MODEL = SimpleNamespace(features=lambda X: np.asarray(X)[:, :1])
DATA = SimpleNamespace(point_sets={"current": np.zeros((4, 2))})


def test_a_failed_final_fit_is_solved_again():
    f = FlakyFitter(fails=1)
    info = pipeline.final_fit_info(f, MODEL, DATA)
    assert info == {"horizon": 7, "objective": 1.5} and f.calls == 2


def test_a_lasting_failure_is_reported(caplog):
    f = FlakyFitter(fails=10)
    with caplog.at_level(logging.WARNING):
        info = pipeline.final_fit_info(f, MODEL, DATA)
    assert "horizon" not in info
    assert f.calls == 1 + pipeline.FINAL_FIT_RETRIES
    assert "final fit of the chosen model failed" in caplog.text
