"""Training data for symbolic regression from a learned numeric V (chapters 2.2.4, 3 and 4).

Given a learner that can export greedy transitions (fuzzy V-iteration), sample states X^D,
apply the approximately optimal action u* of the learned V to get x* = f(x, u*) and
r = rho(x, u*, x*), and pack everything a fitter may read into a :class:`FitData`:

- point sets ``current`` (X^D), ``next`` (x*), ``goal`` (x_des), ``support`` (condition B
  support points: the training states, or K quasi-random points), ``next_all`` (f(x, u_j) for
  every action of U, state-major; only when ``next_all=true``, for the proxy fitters)
- arrays ``target`` (V^D(x) = r + gamma V(x*), Algorithm 6), ``reward``, ``best_action``,
  ``order`` (order classes of the RHS over U, 0 = best), ``state_low``, ``state_high``,
  ``wrap_mask``.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from esrl.derivers import bellman
from esrl.fitters.base import FitData
from esrl.registry import ConfigError

SAMPLERS = ("grid", "sobol", "halton", "uniform")


@dataclass
class SampleConfig:
    #: how X^D is drawn from the state box
    states: str = "grid"
    #: grid points per state dimension (states=grid)
    counts: list[int] = field(default_factory=lambda: [31, 31])
    #: number of states for sobol/halton/uniform
    n_states: int = 1000
    #: condition-B support points: "current" (the training states, chapter 4) or a sampler
    support: str = "current"
    n_support: int = 500
    #: also evaluate f(x, u_j) for every action (proxy fitters of chapter 3)
    next_all: bool = False
    #: order classes: RHS values within this tolerance share a class
    order_tol: float = 1e-9
    seed: int = 0

    def __post_init__(self) -> None:
        if self.states not in SAMPLERS:
            raise ConfigError(f"sr_data.states = {self.states!r} is invalid; valid: {', '.join(SAMPLERS)}")
        if self.support not in ("current",) + SAMPLERS[1:]:
            raise ConfigError(f"sr_data.support = {self.support!r} is invalid; valid: current, sobol, "
                              f"halton, uniform")
        if self.states == "grid" and (not self.counts or any(int(c) < 2 for c in self.counts)):
            raise ConfigError(f"sr_data.counts = {list(self.counts)} is invalid: one count >= 2 per state dimension")
        if self.n_states < 1 or self.n_support < 1:
            raise ConfigError(f"sr_data.n_states = {self.n_states} and n_support = {self.n_support} must be >= 1")


def fit_data_names(cfg: SampleConfig) -> frozenset[str]:
    """Names of the point sets and arrays :func:`build_fit_data` provides with ``cfg`` (so that a
    fitter that needs others is refused before the learner runs)."""
    names = {"current", "next", "goal", "support", "target", "reward", "best_action", "state_low", "state_high",
             "wrap_mask"}
    if cfg.next_all:
        names |= {"next_all", "order"}
    return frozenset(names)


def sample_states(env, how: str, n: int, counts: list[int], seed: int) -> np.ndarray:
    lo, hi = env.state_low, env.state_high
    if how == "grid":
        if len(counts) != env.n_states:
            raise ConfigError(f"sr_data.counts = {list(counts)} has {len(counts)} entries; the env has "
                              f"{env.n_states} state dimensions")
        axes = [np.linspace(lo[d], hi[d], int(c)) for d, c in enumerate(counts)]
        return np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, env.n_states)
    if how == "uniform":
        return np.random.default_rng(seed).uniform(lo, hi, size=(n, env.n_states))
    from scipy.stats import qmc  # imported here: scipy.stats costs ~1 s at every esrl start

    engine = qmc.Sobol(env.n_states, scramble=True, seed=seed) if how == "sobol" else \
        qmc.Halton(env.n_states, scramble=True, seed=seed)
    return qmc.scale(engine.random(n), lo, hi)


def order_classes(G: np.ndarray, tol: float) -> np.ndarray:
    """(N, M) RHS table -> order classes: 0 for the best action(s), 1 for the next value, ..."""
    order = np.empty(G.shape, dtype=np.int64)
    for i, row in enumerate(G):
        levels = np.sort(np.unique(row))[::-1]
        # merge levels closer than tol, from the best one down
        cls, ref, k = np.empty_like(levels, dtype=np.int64), levels[0], 0
        for j, v in enumerate(levels):
            if ref - v > tol:
                k, ref = k + 1, v
            cls[j] = k
        order[i] = cls[np.searchsorted(-levels, -row)]
    return order


def build_fit_data(env, learner, model, cfg: SampleConfig) -> FitData:
    """Sample X^D and export the greedy transitions of ``model`` (a learned numeric V)."""
    if not hasattr(learner, "greedy_transitions"):
        raise ConfigError(f"learner={learner.plugin_name} cannot export greedy transitions for symbolic "
                          f"regression")
    X = sample_states(env, cfg.states, cfg.n_states, cfg.counts, cfg.seed)
    tr = learner.greedy_transitions(env, X, model=model)
    gamma = float(learner.config.gamma)
    points = {"current": X, "next": tr["x_next"], "goal": env.goal[None, :]}
    points["support"] = X if cfg.support == "current" else \
        sample_states(env, cfg.support, cfg.n_support, cfg.counts, cfg.seed + 1)
    arrays = {
        "target": np.asarray(tr["G"], dtype=np.float64),  # V^D(x) = r + gamma V(x*)
        "reward": np.asarray(tr["r"], dtype=np.float64),
        "best_action": np.asarray(tr["index"]),
        "state_low": env.state_low, "state_high": env.state_high, "wrap_mask": env.wrap_mask,
    }
    if cfg.next_all:
        U = model.actions
        points["next_all"] = env.step(np.repeat(X, len(U), axis=0), np.tile(U, (len(X), 1)))
        G = bellman.rhs(env, model, X, U, gamma)
        arrays["order"] = order_classes(G, cfg.order_tol)
    return FitData(point_sets=points, arrays=arrays, gamma=gamma)
