"""Policy derivation from a symbolic proxy-function, thesis section 3.1.4.

P is the fitted symbolic model (``model.value``: for ``fitter=proxy`` the single expression P,
for ``fitter=gproxy`` the weighted sum (3.15)). Every deriver here is batched over states and
breaks ties towards the first maximising action.

- ``raw`` (Algorithm 4): u = argmax_{u in U} P(f(x, u)) over the discrete action set U
  (``model.actions``, the set V was learned on, unless the config gives ``actions``).
- ``hybrid`` (Algorithm 5): the training sample x^j nearest to x (a k-d tree over
  ``model.coverage_states``) decides: if its coverage flag ``model.coverage[j]`` is true,
  u = argmax_U P(f(x, u)); otherwise u = argmax_U [rho(x, u, f(x, u)) + gamma V^(f(x, u))] with
  the numeric V^ the proxy was fitted to (``model.fallback_model``, set by the pipeline).
- ``hybridgrid``: Algorithm 5 over the fine grid A (3.11) instead of U: ``grid_points`` per
  action dimension (thesis default 11), both bounds included, as for ``deriver=grid``.
- ``fuzzy_baseline``: the Baseline of Tables 3.2/3.3, i.e. (3.3) over U with the numeric V^
  (``model.fallback_model`` when the model carries one, else the model itself), so one sweep
  over derivers can hold the fuzzy-V Baseline beside the proxy derivers.

The nearest-neighbour search scales every state dimension to [0, 1] with the env's state box
(``nn_scaled: true``, the scaling of the proxy fitness weights); on a rectangular grid of training
states this gives the same neighbour as the plain Euclidean distance of the thesis.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
from scipy.spatial import cKDTree

from esrl.derivers import bellman
from esrl.derivers.base import Deriver
from esrl.derivers.baseline import check_gamma
from esrl.derivers.grid import action_grid
from esrl.registry import ConfigError, register


@dataclass
class ProxyDeriverConfig:
    #: discount factor of the RHS fallback (hybrid/hybridgrid); experiments set the learner's gamma
    gamma: float = 0.9999
    #: optional override of U (raw, hybrid, fuzzy_baseline): values per action dimension.
    #: Empty: the action set the V model was learned on (model.actions).
    actions: list[Any] = field(default_factory=list)
    #: the fine action grid A of HybridGrid (3.11): points per action dimension (thesis: 11);
    #: accepted (unused) by the other derivers so the bench presets compose with any of them
    grid_points: list[int] = field(default_factory=lambda: [11])
    #: refuse a grid A with more actions than this per decision
    max_actions: int = 20_000
    #: nearest-neighbour search on states scaled to [0, 1] by the env's state box
    nn_scaled: bool = True
    #: bound on (state, action) pairs per env.step call
    max_pairs: int = bellman.DEFAULT_MAX_PAIRS

    def __post_init__(self) -> None:
        check_gamma(self.gamma)
        if self.max_pairs < 1:
            raise ConfigError(f"max_pairs = {self.max_pairs} is invalid: must be >= 1")
        if self.max_actions < 1:
            raise ConfigError(f"max_actions = {self.max_actions} is invalid: must be >= 1")
        if self.actions:
            self.actions = bellman.parse_action_values(self.actions, "actions")
        self.grid_points = bellman.parse_grid_points(self.grid_points)


def proxy_argmax(env, model, X: np.ndarray, U: np.ndarray, max_pairs: int = bellman.DEFAULT_MAX_PAIRS) -> np.ndarray:
    """argmax_{u in U} P(f(x, u)) for every state of X (B, n): action indices (B,).

    The first maximum wins; NaN values count as -inf (all NaN: index 0).
    """
    X = np.atleast_2d(np.asarray(X, dtype=np.float64))
    U = np.atleast_2d(np.asarray(U, dtype=np.float64))
    B, M = X.shape[0], U.shape[0]
    best_i = np.zeros(B, dtype=np.int64)
    best_p = np.full(B, -np.inf)
    for ss, aa in bellman._pair_chunks(B, M, max_pairs):
        xn, _ = bellman._step_pairs(env, X[ss], U[aa])
        P = np.asarray(model.value(xn), dtype=np.float64).reshape(ss.stop - ss.start, aa.stop - aa.start)
        P = np.where(np.isnan(P), -np.inf, P)
        j = np.argmax(P, axis=1)
        p = P[np.arange(P.shape[0]), j]
        better = p > best_p[ss]
        idx = np.arange(ss.start, ss.stop)[better]
        best_i[idx] = j[better] + aa.start
        best_p[idx] = p[better]
    return best_i


class _DiscreteSetDeriver(Deriver):
    """Shared: the action set U (model.actions or the ``actions`` override)."""

    def __init__(self, config: ProxyDeriverConfig):
        super().__init__(config)
        self.actions: np.ndarray | None = None

    @property
    def needs_action_set(self) -> bool:
        """True when U comes from the V model (model.actions), i.e. no ``actions`` override."""
        return not self.config.actions

    def _override_actions(self, env) -> np.ndarray:
        return bellman.override_action_set(self.config.actions, env, f"deriver={self.plugin_name}")

    def check_env(self, env) -> None:
        if self.config.actions:
            self._override_actions(env)

    def _action_set(self, env, model) -> np.ndarray:
        if self.config.actions:
            return self._override_actions(env)
        return bellman.learned_action_set(model, env, f"deriver={self.plugin_name}")

    def bind(self, env, model) -> None:
        super().bind(env, model)
        self.actions = self._action_set(env, model)

    @staticmethod
    def _batch(x: np.ndarray, n: int) -> tuple[np.ndarray, bool]:
        x = np.asarray(x, dtype=np.float64)
        return x.reshape(-1, n), x.ndim == 1


@register("deriver", "raw", config=ProxyDeriverConfig)
class RawDeriver(_DiscreteSetDeriver):
    """Algorithm 4: u = argmax_{u in U} P(f(x, u))."""

    requires = frozenset({"value"})

    def act(self, x: np.ndarray) -> np.ndarray:
        X, single = self._batch(x, self.env.n_states)
        u = self.actions[proxy_argmax(self.env, self.model, X, self.actions, self.config.max_pairs)]
        return u[0] if single else u


@register("deriver", "fuzzy_baseline", config=ProxyDeriverConfig)
class FuzzyBaselineDeriver(_DiscreteSetDeriver):
    """(3.3) over U with the numeric V^ behind a proxy model (Baseline of Tables 3.2/3.3)."""

    requires = frozenset({"value"})
    uses_fit = False  # the pipeline hands it the learned numeric V and runs no regression

    def bind(self, env, model) -> None:
        super().bind(env, model)
        self.value_model = getattr(model, "fallback_model", None) or model

    def act(self, x: np.ndarray) -> np.ndarray:
        X, single = self._batch(x, self.env.n_states)
        idx, _ = bellman.greedy(self.env, self.value_model, X, self.actions, self.config.gamma,
                                self.config.max_pairs)
        u = self.actions[idx]
        return u[0] if single else u


@register("deriver", "hybrid", config=ProxyDeriverConfig)
class HybridDeriver(_DiscreteSetDeriver):
    """Algorithm 5 over U: P where the nearest training sample is covered, else the numeric RHS."""

    requires = frozenset({"value", "coverage"})
    #: the RHS fallback uses the numeric V the learner produced (model.fallback_model)
    needs_learned_v = True

    def check_model(self, model) -> None:
        caps = set(getattr(model, "capabilities", ()))
        missing = set(self.requires) - caps
        if missing:
            raise ConfigError(
                f"deriver={self.plugin_name} needs a V model with {', '.join(sorted(missing))}: the coverage "
                f"flags C of the training samples (Algorithm 5), e.g. from fitter=proxy; "
                f"{type(model).__name__} offers only {', '.join(sorted(caps))}")
        if getattr(model, "fallback_model", None) is None:
            raise ConfigError(f"deriver={self.plugin_name} needs the numeric V the proxy was fitted to "
                              f"(model.fallback_model, set by the pipeline after regression); "
                              f"{type(model).__name__} carries none")
        C = np.asarray(getattr(model, "coverage", None))
        S = np.asarray(getattr(model, "coverage_states", None))
        if C.ndim != 1 or S.ndim != 2 or len(C) != len(S) or len(C) == 0:
            raise ConfigError(f"deriver={self.plugin_name}: model.coverage (N,) and model.coverage_states "
                              f"(N, n) must be set and agree, got shapes {C.shape} and {S.shape}")

    def _decision_set(self, env, model) -> np.ndarray:
        return self._action_set(env, model)

    def bind(self, env, model) -> None:
        Deriver.bind(self, env, model)
        self.actions = self._decision_set(env, model)
        self.fallback = model.fallback_model
        self.covered = np.asarray(model.coverage, dtype=bool).reshape(-1)
        S = np.asarray(model.coverage_states, dtype=np.float64)
        if S.shape[1] != env.n_states:
            raise ConfigError(f"deriver={self.plugin_name}: model.coverage_states has {S.shape[1]} state "
                              f"dimensions; the env has {env.n_states}")
        self._lo = np.asarray(env.state_low, float)
        span = np.asarray(env.state_high, float) - self._lo
        self._span = np.where(span > 0, span, 1.0) if self.config.nn_scaled else np.ones_like(span)
        self.tree = cKDTree(self._scale(S))
        self.last_covered: np.ndarray | None = None  # per state of the last act() call

    def _scale(self, X: np.ndarray) -> np.ndarray:
        return (X - self._lo) / self._span if self.config.nn_scaled else X

    def act(self, x: np.ndarray) -> np.ndarray:
        X, single = self._batch(x, self.env.n_states)
        _, nn = self.tree.query(self._scale(X))
        use_p = self.covered[np.asarray(nn, dtype=np.int64)]
        idx = np.zeros(len(X), dtype=np.int64)
        if use_p.any():
            idx[use_p] = proxy_argmax(self.env, self.model, X[use_p], self.actions, self.config.max_pairs)
        if (~use_p).any():
            idx[~use_p], _ = bellman.greedy(self.env, self.fallback, X[~use_p], self.actions,
                                            self.config.gamma, self.config.max_pairs)
        self.last_covered = use_p
        u = self.actions[idx]
        return u[0] if single else u


@register("deriver", "hybridgrid", config=ProxyDeriverConfig)
class HybridGridDeriver(HybridDeriver):
    """Algorithm 5 over the fine grid A (3.11) of ``grid_points`` values per action dimension."""

    needs_action_set = False  # the grid A, not U

    def check_env(self, env) -> None:
        points = bellman.broadcast_per_dim(self.config.grid_points, env.n_actions,
                                           "deriver=hybridgrid: grid_points")
        size = int(np.prod(points))
        if size > self.config.max_actions:
            raise ConfigError(f"deriver=hybridgrid: grid_points = {list(points)} gives {size} actions per "
                              f"decision, more than max_actions = {self.config.max_actions}; use fewer points "
                              f"or raise deriver.max_actions")

    def _decision_set(self, env, model) -> np.ndarray:
        return action_grid(env, self.config.grid_points)
