"""Fuzzy V-iteration, thesis section 1.3.2, (1.6)-(1.7).

    theta_i <- max_{u in U} [ r(s_i, u) + gamma theta^T phi(f(s_i, u)) ],   i = 1..N,

stopped when ||theta_j - theta_{j-1}||_inf <= epsilon. The s_i are the nodes of a
:class:`~esrl.models.fuzzy.TriangularBasis` on the env's state box and U is the Cartesian product
of the configured per-dimension action values.

Everything that does not depend on theta is computed once: the N*M next states f(s_i, u_j) (one
batched, chunked env.step), their rewards r (N*M,) and the basis weights of all next states as
one sparse matrix P (N*M, N) in state-major layout (row i*M + j is (s_i, u_j)). The fuzzy Bellman
operator is then T(theta) = max over axis 1 of (r + gamma P theta).reshape(N, M).

Solvers (same operator, same fixed point):

``value_iteration``
    Plain iteration of T, exactly (1.6)-(1.7).
``policy_iteration`` (default)
    Howard's policy iteration on T: evaluate the greedy policy pi by solving the sparse linear
    system (I - gamma P_pi) theta = r_pi (LU for small N, BiCGSTAB warm-started from the
    previous theta for large N; see ``linear_solver``), improve greedily, and keep the current
    action unless
    another improves on it by more than ``tie_tolerance * epsilon`` (this makes it terminate in
    floating point). At the end max_i (T theta - theta)_i <= tie_tolerance * epsilon, and
    value-iteration sweeps follow until the thesis rule ||theta_j - theta_{j-1}||_inf <= epsilon
    holds (normally after one sweep), so the returned theta satisfies (1.7) exactly as the plain
    solver's does. Both results lie within gamma * epsilon / (1 - gamma) of the fixed point.
"""
from __future__ import annotations

import logging
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from esrl.derivers import bellman
from esrl.learners.base import Learner, LearnResult
from esrl.models.fuzzy import FuzzyV, TriangularBasis, check_grid_counts
from esrl.registry import ConfigError, register

log = logging.getLogger(__name__)

SOLVERS = ("value_iteration", "policy_iteration")
LINEAR_SOLVERS = ("auto", "direct", "iterative")


@dataclass
class FuzzyVIConfig:
    """Defaults are the 1-DOF pendulum of thesis Table 2.1."""

    #: grid points per state dimension, B = [b_1..b_n] (one entry per state dimension).
    #: A wrapped dimension counts both ends of its box (see esrl.models.fuzzy).
    counts: list[int] = field(default_factory=lambda: [21, 21])
    #: discrete values per action dimension; U is their Cartesian product. A single list
    #: applies to every action dimension (e.g. [[0, 0.3, 0.6]] for all five magman coils).
    actions: list[Any] = field(default_factory=lambda: [[-2.0, -1.0, 0.0, 1.0, 2.0]])
    gamma: float = 0.9999
    epsilon: float = 1e-5
    #: cap on value-iteration sweeps, and separately on policy-iteration improvement steps
    max_iterations: int = 100_000
    solver: str = "policy_iteration"
    #: policy iteration keeps the current action unless another is better by more than
    #: tie_tolerance * epsilon; must be in (0, 1] so one final sweep meets the stopping rule
    tie_tolerance: float = 0.1
    #: cap on policy-improvement steps; if reached, value-iteration sweeps take over
    max_policy_iterations: int = 200
    #: how policy iteration solves (I - gamma P_pi) theta = r_pi: "direct" (sparse LU),
    #: "iterative" (BiCGSTAB from the previous theta, falling back to LU if it fails), or
    #: "auto": direct up to ``direct_max_n`` samples, iterative above (LU fill-in of the
    #: 4-D double-pendulum grid takes seconds per solve; BiCGSTAB about 0.1 s)
    linear_solver: str = "auto"
    direct_max_n: int = 5000
    #: bound on (state, action) pairs per env.step call while building the model
    max_pairs: int = bellman.DEFAULT_MAX_PAIRS
    #: seconds between progress log lines
    log_interval_s: float = 2.0

    def __post_init__(self) -> None:
        if not (0.0 <= self.gamma < 1.0):
            raise ConfigError(f"gamma = {self.gamma} is invalid: fuzzy V-iteration needs 0 <= gamma < 1")
        if not (self.epsilon > 0.0):
            raise ConfigError(f"epsilon = {self.epsilon} is invalid: must be > 0")
        if self.max_iterations < 1:
            raise ConfigError(f"max_iterations = {self.max_iterations} is invalid: must be >= 1")
        if self.solver not in SOLVERS:
            raise ConfigError(f"solver = {self.solver!r} is invalid; valid solvers: {', '.join(SOLVERS)}")
        if self.linear_solver not in LINEAR_SOLVERS:
            raise ConfigError(f"linear_solver = {self.linear_solver!r} is invalid; valid: "
                              f"{', '.join(LINEAR_SOLVERS)}")
        if self.max_policy_iterations < 1:
            raise ConfigError(f"max_policy_iterations = {self.max_policy_iterations} is invalid: must be >= 1")
        if not (0.0 < self.tie_tolerance <= 1.0):
            raise ConfigError(f"tie_tolerance = {self.tie_tolerance} is invalid: must be in (0, 1]")
        if self.max_pairs < 1:
            raise ConfigError(f"max_pairs = {self.max_pairs} is invalid: must be >= 1")
        self.counts = check_grid_counts(self.counts)
        self.actions = bellman.parse_action_values(self.actions, "actions")


class FuzzyBellman:
    """The fuzzy Bellman operator of one (env, basis, U, gamma), with P and r precomputed."""

    def __init__(self, env, basis: TriangularBasis, U: np.ndarray, gamma: float,
                 max_pairs: int = bellman.DEFAULT_MAX_PAIRS):
        self.basis, self.U, self.gamma = basis, U, float(gamma)
        self.N, self.M = basis.size, U.shape[0]
        S = basis.centers
        xn, r = bellman.transitions(env, S, U, max_pairs)
        if not np.all(np.isfinite(r)):
            i = int(np.nonzero(~np.isfinite(r))[0][0])
            raise ValueError(f"non-finite reward {r[i]} at state {S[i // self.M].tolist()}, "
                             f"action {U[i % self.M].tolist()}")
        self.r = r
        self.r_mat = r.reshape(self.N, self.M)
        self.cols, self.wts = basis.corners(xn)  # (N*M, 2^n) each
        K = self.cols.shape[1]
        self.P = sp.csr_matrix((self.wts.reshape(-1), self.cols.reshape(-1),
                                np.arange(0, self.N * self.M * K + 1, K)),
                               shape=(self.N * self.M, self.N))
        self._gP = (self.gamma * self.P).tocsr()

    def q(self, theta: np.ndarray) -> np.ndarray:
        """(N, M) table r(s_i, u_j) + gamma theta^T phi(f(s_i, u_j)), contiguous."""
        return (self.r + self._gP @ theta).reshape(self.N, self.M)

    def apply(self, theta: np.ndarray) -> np.ndarray:
        """T(theta), (1.6)."""
        return self.q(theta).max(axis=1)

    def policy_matrix(self, policy: np.ndarray) -> tuple[sp.csr_matrix, np.ndarray]:
        """(A, r_pi) with A = I - gamma P_pi for the policy (N,) of action indices."""
        rows = np.arange(self.N) * self.M + policy
        K = self.cols.shape[1]
        P_pi = sp.csr_matrix((self.wts[rows].reshape(-1), self.cols[rows].reshape(-1),
                              np.arange(0, self.N * K + 1, K)), shape=(self.N, self.N))
        return (sp.identity(self.N, format="csr") - self.gamma * P_pi).tocsr(), self.r[rows]

    def evaluate(self, policy: np.ndarray, method: str = "direct", x0: np.ndarray | None = None,
                 rtol: float = 1e-13) -> np.ndarray:
        """theta_pi solving (I - gamma P_pi) theta = r_pi.

        ``direct``: sparse LU (exact to rounding). ``iterative``: BiCGSTAB started from ``x0``
        to relative residual ``rtol``; if it does not get there, the LU solve is used.
        """
        A, b = self.policy_matrix(policy)
        if method == "iterative":
            x, info = spla.bicgstab(A, b, x0=x0, rtol=rtol, atol=0.0, maxiter=20 * int(np.sqrt(self.N)) + 1000)
            if info == 0 and np.all(np.isfinite(x)):
                return x
            log.debug("fuzzy_vi: BiCGSTAB did not converge (info %d); using the sparse LU solve", info)
        return spla.spsolve(A.tocsc(), b)


@register("learner", "fuzzy_vi", config=FuzzyVIConfig)
class FuzzyVI(Learner):
    """Fuzzy V-iteration on an equidistant grid of the env's state box."""

    #: capabilities of the V models this learner produces (checked against the deriver early)
    model_capabilities = FuzzyV.capabilities

    def __init__(self, config: FuzzyVIConfig):
        self.config = config
        self.model: FuzzyV | None = None

    def check_env(self, env) -> None:
        """ConfigError now (before any computation) if counts or actions do not fit the env."""
        self.basis(env)
        self.action_set(env)

    # --- setup ----------------------------------------------------------------------------------
    def action_set(self, env) -> np.ndarray:
        """U (M, m) for this env, checked against the env's action box."""
        values = bellman.broadcast_per_dim(self.config.actions, env.n_actions, "learner=fuzzy_vi: actions")
        U = bellman.action_product(values)
        bellman.check_actions_in_box(U, env, "learner=fuzzy_vi")
        return U

    def basis(self, env) -> TriangularBasis:
        counts = self.config.counts
        if len(counts) != env.n_states:
            names = getattr(env, "state_names", ())
            raise ConfigError(f"learner=fuzzy_vi: counts = {counts} has {len(counts)} entries but the env "
                              f"has {env.n_states} state dimensions {tuple(names)}; give one count per "
                              f"state dimension")
        return TriangularBasis(env.state_low, env.state_high, counts, env.wrap_mask)

    def operator(self, env) -> FuzzyBellman:
        return FuzzyBellman(env, self.basis(env), self.action_set(env), self.config.gamma,
                            self.config.max_pairs)

    # --- learning -------------------------------------------------------------------------------
    def learn(self, env, seed: int = 0) -> LearnResult:
        """Deterministic: ``seed`` is accepted for the interface and not used."""
        cfg = self.config
        t0 = time.perf_counter()
        T = self.operator(env)
        t_setup = time.perf_counter() - t0
        log.info("fuzzy_vi: N=%d samples x M=%d actions, gamma=%g, epsilon=%g, solver=%s (setup %.3f s)",
                 T.N, T.M, cfg.gamma, cfg.epsilon, cfg.solver, t_setup)
        if cfg.solver == "policy_iteration":
            theta, info = self._policy_iteration(T, t0)
        else:
            theta, info = self._value_iteration(T, np.zeros(T.N), t0)
        info.update(solver=cfg.solver, runtime_s=time.perf_counter() - t0, setup_s=t_setup,
                    n_samples=T.N, n_actions=T.M)
        level = logging.INFO if info["converged"] else logging.WARNING
        log.log(level, "fuzzy_vi: %s after %d iterations, residual %.3g, %.3f s",
                "converged" if info["converged"] else "NOT converged", info["iterations"],
                info["residual"], info["runtime_s"])
        self.model = FuzzyV(T.basis, theta, actions=T.U, gamma=cfg.gamma, info=dict(info))
        self._operator = T
        return LearnResult(model=self.model, info=info)

    def _value_iteration(self, T: FuzzyBellman, theta: np.ndarray, t0: float, sweeps0: int = 0):
        cfg = self.config
        residual = np.inf
        last_log = time.perf_counter()
        j = 0
        while j < cfg.max_iterations:
            new = T.apply(theta)
            residual = float(np.max(np.abs(new - theta)))
            theta = new
            j += 1
            if residual <= cfg.epsilon:
                break
            now = time.perf_counter()
            if now - last_log >= cfg.log_interval_s:
                log.info("fuzzy_vi: iteration %d, residual %.3g (%.1f s)", sweeps0 + j, residual, now - t0)
                last_log = now
        info = {"iterations": sweeps0 + j, "sweeps": j, "residual": residual,
                "converged": residual <= cfg.epsilon}
        return theta, info

    def _policy_iteration(self, T: FuzzyBellman, t0: float):
        cfg = self.config
        tol = cfg.tie_tolerance * cfg.epsilon
        Q = T.r_mat
        policy = np.argmax(Q, axis=1)  # greedy for theta = 0
        rows = np.arange(T.N)
        method = cfg.linear_solver
        if method == "auto":
            method = "direct" if T.N <= cfg.direct_max_n else "iterative"
        k = 0
        stable = False
        theta = np.zeros(T.N)
        while k < min(cfg.max_iterations, cfg.max_policy_iterations):
            theta = T.evaluate(policy, method, x0=theta)
            k += 1
            Q = T.q(theta)
            best = np.argmax(Q, axis=1)
            gain = Q[rows, best] - Q[rows, policy]
            change = gain > tol
            n_changed = int(np.count_nonzero(change))
            log.debug("fuzzy_vi: policy iteration %d, %d actions changed, max gain %.3g",
                      k, n_changed, float(gain.max()))
            if n_changed == 0:
                stable = True
                break
            policy[change] = best[change]
        log.info("fuzzy_vi: policy iteration %s after %d evaluations (%s solve, %.3f s)",
                 "stable" if stable else "stopped at its iteration cap", k, method, time.perf_counter() - t0)
        theta, info = self._value_iteration(T, theta, t0, sweeps0=k)
        info.update(policy_iterations=k, policy_stable=stable, linear_solver=method)
        return theta, info

    # --- use of the learned V ---------------------------------------------------------------------
    def greedy_transitions(self, env, X: np.ndarray, model: FuzzyV | None = None) -> dict[str, np.ndarray]:
        """Greedy action over U under the learned V for any states X (B, n), and its transition.

        Returns ``dict(x, u_star, x_next, r, index, G)`` (see
        :func:`esrl.derivers.bellman.greedy_transitions`); gamma is this learner's.
        """
        model = model if model is not None else self.model
        if model is None:
            raise RuntimeError("greedy_transitions needs a learned model: call learn() first or pass model=")
        U = model.actions if model.actions is not None else self.action_set(env)
        return bellman.greedy_transitions(env, model, X, U, self.config.gamma, self.config.max_pairs)
