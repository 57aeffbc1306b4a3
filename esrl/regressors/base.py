"""The regressor interface: (FitData, fitter) -> a linear-in-parameters V model.

A regressor proposes features p_1..p_q (evolved expressions, basis functions, ...), asks the
fitter for coefficients and a fitness, and returns the best model it found together with the
Pareto front of (complexity, fitness) over the models it saw.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any


@dataclass
class RegressionResult:
    model: Any  # a VModel (esrl.models.symbolic.SymbolicV for symbolic regressors)
    fitness: float
    pareto: list[dict[str, Any]] = field(default_factory=list)  # [{"complexity", "fitness", "model"}]
    info: dict[str, Any] = field(default_factory=dict)
    state: Any = None  # opaque warm-start state (e.g. the final SNGP population)


class Regressor:
    #: capabilities of the fitted models (VModel.capabilities), checked against the deriver when
    #: the config is composed; None: not declared (not checked)
    model_capabilities: frozenset[str] | None = None

    def fit(self, data, fitter, seed: int, warm_start: Any = None) -> RegressionResult:
        raise NotImplementedError
