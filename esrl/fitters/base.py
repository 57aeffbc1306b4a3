"""The fitter interface: feature matrices -> coefficients and a fitness (lower is better).

A fitter works for any linear-in-parameters model V(x) = beta_0 + sum_j beta_j p_j(x): SNGP
features, fuzzy basis functions, anything that can evaluate features on named point sets.

``FitData`` is the fixed learning problem: named point sets (states on which the features are
evaluated) and named arrays (targets, rewards, ...). A fitter declares the point sets it needs
(``needs``, point sets only) and the arrays it reads (``needs_arrays``); the regressor evaluates
its q features on each point set of ``needs`` and calls
``fit(features)`` with ``features[name]`` of shape (len(point_sets[name]), q) (no bias column:
the fitter adds beta_0). Point-set names used by the built-in fitters:

- ``current``: states x_i (N, n); ``next``: x*_i = f(x_i, u*_i) (N, n)
- ``goal``: the goal state (1, n); ``support``: condition-B support points (K, n)
- ``next_all``: f(x_i, u_j) for every action, (N*M, n) in state-major order (proxy fitters)
- ``test``: states of test trajectories, concatenated (horizon weighting)

and array names: ``target`` (N,) V targets, ``reward`` (N,) r_i = rho(x_i, u*_i, x*_i),
``order`` (N, M) order classes (proxy), ``best_action`` (N,) index of the optimal action
(generalised proxy), ``state_low``/``state_high`` (n,) the state box and optional ``wrap_mask``
(proxy weights), ``test_lengths`` (number of states per test trajectory). ``gamma`` is the
discount factor.

Fitters must never raise on a bad candidate: an infeasible or failed solve returns
``FitResult(fitness=inf, feasible=False, reason=...)``.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np


@dataclass
class FitData:
    point_sets: dict[str, np.ndarray]
    arrays: dict[str, np.ndarray] = field(default_factory=dict)
    gamma: float = 1.0

    def require(self, names, who: str) -> None:
        missing = [n for n in names if n not in self.point_sets and n not in self.arrays]
        if missing:
            have = sorted(set(self.point_sets) | set(self.arrays))
            raise ValueError(f"{who} needs data {', '.join(missing)}; the data set has {', '.join(have)}")


@dataclass
class FitResult:
    coef: np.ndarray  # (q + 1,): [beta_0, beta_1, ..., beta_q]
    fitness: float  # lower is better; inf when infeasible / failed
    feasible: bool = True
    reason: str = ""
    info: dict[str, Any] = field(default_factory=dict)


class Fitter:
    #: point sets the fitter reads from FitData: the regressor evaluates the features on each
    needs: tuple[str, ...] = ("current",)
    #: arrays the fitter reads from FitData (no features are evaluated on them)
    needs_arrays: tuple[str, ...] = ()
    #: capabilities the fitter adds to the fitted model (``annotate``), e.g. the proxy's coverage
    adds_capabilities: frozenset[str] = frozenset()

    def __init__(self, config):
        self.config = config
        self.data: FitData | None = None

    def bind(self, data: FitData) -> None:
        """Attach the fixed problem (precompute what does not depend on the features)."""
        data.require(tuple(self.needs) + tuple(self.needs_arrays),
                     f"fitter={getattr(self, 'plugin_name', type(self).__name__)}")
        self.data = data

    def fit(self, features: dict[str, np.ndarray], changed: int | None = None) -> FitResult:
        """Fit coefficients for these features. ``changed`` (optional) is the index of the only
        column that differs from the previous call, so a solver may warm-start."""
        raise NotImplementedError

    def reject(self) -> None:
        """The caller dropped the candidate of the last :meth:`fit`; its next fit will be for
        features close to those of the fit before it (hill climbing reverts a rejected
        mutation). A fitter that keeps solver state between fits may go back to the state of
        that earlier fit; by default nothing happens."""
