"""The environment interface: a deterministic model x_{k+1} = f(x_k, u_k), r = rho(x, u, x').

Everything is batched and float64: states are (B, n), actions (B, m). An env holds no episode
state; the simulator owns the trajectory. Subclasses implement the continuous dynamics
``dynamics(x, u)`` (and its sympy twin ``symbolic_dynamics``); integration, wrapping of angles,
reward and initial-state sampling are shared here.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from functools import cached_property
from typing import Any

import numpy as np

from esrl.registry import ConfigError


def wrap_angle(a: np.ndarray) -> np.ndarray:
    """Wrap into [-pi, pi)."""
    return (a + np.pi) % (2.0 * np.pi) - np.pi


def check_positive(config: Any, *names: str) -> None:
    """Raise ConfigError unless every named config field is a finite number > 0."""
    for name in names:
        v = getattr(config, name)
        if not (np.isfinite(v) and v > 0):
            raise ConfigError(f"{name} = {v} is invalid: must be a finite number > 0")


def check_nonnegative(config: Any, *names: str) -> None:
    """Raise ConfigError unless every named config field is a finite number >= 0."""
    for name in names:
        v = getattr(config, name)
        if not (np.isfinite(v) and v >= 0):
            raise ConfigError(f"{name} = {v} is invalid: must be a finite number >= 0")


def check_state_indices(name: str, dims, null_means: str) -> list[int] | None:
    """None, or ``dims`` as a non-empty list of ints >= 0; ConfigError otherwise (the env's
    dimension count is checked where the env is known)."""
    if dims is None:
        return None
    dims = list(dims)
    if not dims or any(isinstance(d, bool) or int(d) != d or d < 0 for d in dims):
        raise ConfigError(f"{name} = {dims} is invalid: must be null ({null_means}) or a "
                          "non-empty list of state indices >= 0")
    return [int(d) for d in dims]


@dataclass
class EnvConfig:
    """Fields shared by every env. Lists left empty take the env's thesis defaults."""

    dt: float = 0.01
    substeps: int = 1  # RK4 steps per dt
    state_low: list[float] = field(default_factory=list)
    state_high: list[float] = field(default_factory=list)
    action_low: list[float] = field(default_factory=list)
    action_high: list[float] = field(default_factory=list)
    goal: list[float] = field(default_factory=list)
    goal_action: list[float] = field(default_factory=list)
    # Initial states are drawn uniformly from this sub-box (defaults to the state box).
    init_low: list[float] = field(default_factory=list)
    init_high: list[float] = field(default_factory=list)
    reward: Any = None  # a reward plugin config node (see esrl.envs.rewards)

    def __post_init__(self) -> None:
        if not self.dt > 0:
            raise ConfigError(f"dt = {self.dt} is invalid: must be > 0")
        if self.substeps < 1:
            raise ConfigError(f"substeps = {self.substeps} is invalid: must be >= 1")


class Env:
    """Base class. Subclasses set the class attributes below and implement ``dynamics``."""

    Config = EnvConfig
    state_names: tuple[str, ...] = ()
    action_names: tuple[str, ...] = ()
    wrap_dims: tuple[int, ...] = ()  # indices of angles wrapped into [-pi, pi)
    # Thesis defaults used where the config leaves a list empty.
    default_state_low: tuple[float, ...] = ()
    default_state_high: tuple[float, ...] = ()
    default_action_low: tuple[float, ...] = ()
    default_action_high: tuple[float, ...] = ()
    default_goal: tuple[float, ...] = ()
    default_goal_action: tuple[float, ...] | None = None  # None: zeros

    def __init__(self, config: EnvConfig):
        self.config = config
        n, m = self.n_states, self.n_actions
        self.state_low = self._vector("state_low", config.state_low, self.default_state_low, n)
        self.state_high = self._vector("state_high", config.state_high, self.default_state_high, n)
        self.action_low = self._vector("action_low", config.action_low, self.default_action_low, m)
        self.action_high = self._vector("action_high", config.action_high, self.default_action_high, m)
        self.goal = self._vector("goal", config.goal, self.default_goal, n)
        ga = self.default_goal_action if self.default_goal_action is not None else (0.0,) * m
        self.goal_action = self._vector("goal_action", config.goal_action, ga, m)
        self.init_low = self._vector("init_low", config.init_low, tuple(self.state_low), n)
        self.init_high = self._vector("init_high", config.init_high, tuple(self.state_high), n)
        for lo, hi, what in ((self.state_low, self.state_high, "state"),
                             (self.action_low, self.action_high, "action"),
                             (self.init_low, self.init_high, "init")):
            bad = np.nonzero(~(lo <= hi))[0]
            if bad.size:
                i = int(bad[0])
                raise ConfigError(f"{what}_low[{i}] = {lo[i]} exceeds {what}_high[{i}] = {hi[i]}")
        self.wrap_mask = np.zeros(n, dtype=bool)
        self.wrap_mask[list(self.wrap_dims)] = True
        self.dt = float(config.dt)
        from esrl.envs.rewards import build_reward

        self.reward_fn = build_reward(config.reward, self)

    # --- sizes -------------------------------------------------------------------------------
    @property
    def n_states(self) -> int:
        return len(self.state_names)

    @property
    def n_actions(self) -> int:
        return len(self.action_names)

    @staticmethod
    def _vector(key: str, given: list[float], default: tuple[float, ...], size: int) -> np.ndarray:
        values = list(given) if len(given) else list(default)
        if len(values) != size:
            raise ConfigError(f"{key} = {values} has length {len(values)}; expected {size} values")
        return np.asarray(values, dtype=np.float64)

    # --- dynamics ------------------------------------------------------------------------------
    def dynamics(self, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        """Continuous-time xdot = F(x, u), batched (B, n), (B, m) -> (B, n).

        Subclasses implement either this or ``dynamics_t`` (the same F on transposed arrays).
        """
        if type(self).dynamics_t is Env.dynamics_t:
            raise NotImplementedError
        x = np.asarray(x, dtype=np.float64)
        u = np.asarray(u, dtype=np.float64)
        if x.ndim == 1:  # a single state
            return self.dynamics(x[None], u.reshape(1, -1))[0]
        return np.ascontiguousarray(self.dynamics_t(x.T, u.T).T)

    def dynamics_t(self, xt: np.ndarray, ut: np.ndarray) -> np.ndarray:
        """Optional fast path: F on transposed arrays, (n, B), (m, B) -> new (n, B) array.

        Working on rows (one contiguous array per state variable) lets an env compute each
        trigonometric term once and use in-place ufuncs; ``integrate`` then runs RK4 on
        transposed contiguous arrays. Must not modify its inputs.
        """
        raise NotImplementedError

    def symbolic_dynamics(self, x: Any, u: Any) -> Any:
        """The same F as a sympy Matrix of sympy symbols ``x`` (n) and ``u`` (m)."""
        raise NotImplementedError

    #: Optional: ``scalar_dynamics()`` -> (f, params) with f(*params, x_0.., u_0..) -> tuple of
    #: the n derivatives, plain scalar arithmetic (numba-compilable) in exactly the operation
    #: order of ``dynamics_t``. esrl.trajopt.kernels compiles RK4 rollouts from it (checked bit
    #: for bit against ``integrate``). None: no compiled rollouts.
    scalar_dynamics = None

    def integrate(self, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        """Raw RK4 over dt (``substeps`` steps), without wrapping or post-processing."""
        if np.ndim(x) == 1:  # a single state
            return self.integrate(np.asarray(x)[None], np.asarray(u).reshape(1, -1))[0]
        h = self.dt / self.config.substeps
        if type(self).dynamics_t is not Env.dynamics_t:
            return self._integrate_t(x, u, h)
        for _ in range(self.config.substeps):
            k1 = self.dynamics(x, u)
            k2 = self.dynamics(x + 0.5 * h * k1, u)
            k3 = self.dynamics(x + 0.5 * h * k2, u)
            k4 = self.dynamics(x + h * k3, u)
            x = x + (h / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
        return x

    def _integrate_t(self, x: np.ndarray, u: np.ndarray, h: float) -> np.ndarray:
        """RK4 on transposed contiguous (n, B) arrays with few temporaries (same result)."""
        f = self.dynamics_t
        xt = np.ascontiguousarray(np.asarray(x, dtype=np.float64).T)
        ut = np.ascontiguousarray(np.asarray(u, dtype=np.float64).T)
        xs = np.empty_like(xt)
        for _ in range(self.config.substeps):
            acc = f(xt, ut)                      # k1
            np.multiply(acc, 0.5 * h, out=xs)
            xs += xt
            k = f(xs, ut)                        # k2
            np.multiply(k, 0.5 * h, out=xs)
            xs += xt
            k *= 2.0
            acc += k
            k = f(xs, ut)                        # k3
            np.multiply(k, h, out=xs)
            xs += xt
            k *= 2.0
            acc += k
            acc += f(xs, ut)                     # k4
            acc *= h / 6.0
            acc += xt
            xt = acc
        return np.ascontiguousarray(xt.T)

    def post_step(self, x: np.ndarray, x_next: np.ndarray) -> np.ndarray:
        """Hook for non-smooth effects (rail stops, crashes). Default: wrap angles."""
        return self.wrap(x_next)

    def wrap(self, x: np.ndarray) -> np.ndarray:
        if self.wrap_dims:
            x = x.copy()
            x[:, self.wrap_mask] = wrap_angle(x[:, self.wrap_mask])
        return x

    def step(self, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        """x_{k+1} = f(x_k, u_k): (B, n), (B, m) -> (B, n), float64."""
        x = np.asarray(x, dtype=np.float64)
        u = np.asarray(u, dtype=np.float64)
        if x.ndim == 1:  # a single state
            return self.step(x[None], u.reshape(1, -1))[0]
        return self.post_step(x, self.integrate(x, u))

    def reward(self, x: np.ndarray, u: np.ndarray, x_next: np.ndarray) -> np.ndarray:
        """rho(x, u, x'): (B,). Negative everywhere except at the goal."""
        return self.reward_fn(x, u, x_next)

    def frozen(self, x: np.ndarray) -> np.ndarray:
        """(B,) bool: states the episode can no longer leave (a crashed drone). Default none."""
        return np.zeros(len(x), dtype=bool)

    def to_absorbing(self, x: np.ndarray) -> np.ndarray | None:
        """States ``x`` moved into the set ``frozen`` describes (e.g. the drone put on the ground), or
        None when the env has no absorbing states (the default)."""
        return None

    # --- helpers -------------------------------------------------------------------------------
    def sample_initial_states(self, n: int, seed: int | np.random.Generator) -> np.ndarray:
        """n states uniform in [init_low, init_high], reproducible from ``seed``."""
        rng = seed if isinstance(seed, np.random.Generator) else np.random.default_rng(seed)
        return rng.uniform(self.init_low, self.init_high, size=(n, self.n_states))

    def scale_state(self, x: np.ndarray) -> np.ndarray:
        """Map every state dimension onto [0, 1] using the state box."""
        span = np.where(self.state_high > self.state_low, self.state_high - self.state_low, 1.0)
        return (np.asarray(x) - self.state_low) / span

    def state_difference(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """x - y with wrapped dimensions taken the short way round."""
        d = np.asarray(x, dtype=np.float64) - np.asarray(y, dtype=np.float64)
        if self.wrap_dims:
            d[..., self.wrap_mask] = wrap_angle(d[..., self.wrap_mask])
        return d

    def __getstate__(self) -> dict:
        # Compiled sympy functions and per-thread work arrays are rebuilt on demand.
        state = self.__dict__.copy()
        state.pop("symbolic", None)
        state.pop("_tls", None)
        return state

    @cached_property
    def symbolic(self):
        """The sympy model of this env (continuous, Euler, RK4, reward) and compiled functions."""
        from esrl.envs.symbolic import SymbolicModel

        return SymbolicModel(self)

    # Position/angle dimensions used for the chapter 5 distance D_t.
    position_dims: tuple[int, ...] = ()
    # Dimensions the success test S_t checks against the goal band (empty: every dimension, the
    # thesis' "the last 25 steps lie within 5 % around the goal state"); ``eval.success_dims``
    # overrides it per run.
    success_dims: tuple[int, ...] = ()
