"""Initial control guesses for the multi-start solver, deterministic from a numpy Generator.

The swing-up has true local minima (hanging still; swinging up the wrong way round; one swing
too many), so the solver runs several starts of every initial state in one batch:

``zero``    the goal action (clipped into the action box) at every step: the naive guess.
``lqr``     the closed-loop rollout of the infinite-horizon LQR of the linearisation at the goal
            (clipped): nearly optimal close to the goal, e.g. braking a pendulum that passes the
            top, where iLQR from open-loop guesses settles for a full extra turn.
``bang``    bang-bang square waves between the action bounds with a random period (log-uniform
            between 4 dt and the horizon) and phase: energy pumping for oscillators.
``smooth``  a random sum of three cosines (frequencies up to N/8 cycles over the horizon),
            squashed into the action box.
``policy``  the closed-loop rollout of the env's own guide controller ``env.guide_action(x)``
            (the drone's cascaded attitude / position controller), for envs that have one: the
            open-loop guesses make a thrown drone crash, and the crash leaves no gradient. Added
            automatically as the first start of every such env (other envs: ignored).
``pymoo``   a global search (pymoo's differential evolution) over piecewise-constant control
            sequences with ``knots`` pieces, minimising the rollout cost plus a terminal goal
            penalty; the best few sequences are returned. Used for retries (it costs a few
            hundred batched rollouts).
"""
from __future__ import annotations

import weakref

import numpy as np

from esrl.registry import ConfigError

KINDS = ("zero", "lqr", "bang", "smooth", "pymoo", "policy")


def check_kinds(kinds) -> list[str]:
    kinds = [str(k) for k in kinds]
    bad = [k for k in kinds if k not in KINDS]
    if bad or not kinds:
        raise ConfigError(f"starts = {kinds} is invalid: each entry one of {', '.join(KINDS)} (non-empty)")
    return kinds


def zero_guess(env, N: int) -> np.ndarray:
    u = np.clip(np.asarray(env.goal_action, dtype=np.float64), env.action_low, env.action_high)
    return np.broadcast_to(u, (N, env.n_actions)).copy()


def bang_guess(env, N: int, rng: np.random.Generator) -> np.ndarray:
    m = env.n_actions
    k = np.arange(N)[:, None]
    period = np.exp(rng.uniform(np.log(4.0), np.log(max(N, 5)), size=m))
    phase = rng.uniform(0.0, 2.0 * np.pi, size=m)
    s = np.sin(2.0 * np.pi * k / period + phase) >= 0
    return np.where(s, env.action_high, env.action_low).astype(np.float64)


def smooth_guess(env, N: int, rng: np.random.Generator) -> np.ndarray:
    m = env.n_actions
    t = np.arange(N)[:, None, None] / max(N, 1)
    freq = rng.uniform(0.5, max(1.0, N / 8.0), size=(1, 3, m))
    phase = rng.uniform(0.0, 2.0 * np.pi, size=(1, 3, m))
    amp = rng.normal(size=(1, 3, m))
    z = (amp * np.cos(2.0 * np.pi * freq * t + phase)).sum(axis=1) * 1.5
    mid = 0.5 * (env.action_low + env.action_high)
    half = 0.5 * (env.action_high - env.action_low)
    return mid + half * np.tanh(z)


def pymoo_guesses(problem, x0: np.ndarray, n_out: int, rng: np.random.Generator, knots: int = 10,
                  pop_size: int = 40, generations: int = 30, goal_weight: float = 100.0) -> np.ndarray:
    """Best ``n_out`` piecewise-constant sequences found by differential evolution (pymoo)."""
    from pymoo.algorithms.soo.nonconvex.de import DE
    from pymoo.core.problem import Problem as MooProblem
    from pymoo.optimize import minimize

    p = problem
    N, m = p.N, p.m
    knots = max(1, min(int(knots), N))
    edges = np.minimum((np.arange(N) * knots) // N, knots - 1)

    def expand(Z):
        Zk = Z.reshape(len(Z), knots, m)
        return Zk[:, edges, :]

    x0 = np.asarray(x0, dtype=np.float64).reshape(1, -1)

    def cost_of(Z):
        U = expand(Z)
        # a diverging candidate costs 1e300 (below), so its overflow is not worth a warning
        with np.errstate(over="ignore", invalid="ignore"):
            X = p.rollout(np.repeat(x0, len(U), axis=0), U)
            c = p.stage_costs(X, U).sum(axis=1)
            h = p.goal_residual(X[:, -1])
            scale = 1.0 + np.abs(c) / N
            J = c + goal_weight * scale * N * np.einsum("bi,bi->b", h, h)
        return np.where(np.isfinite(J), J, 1e300)

    class _P(MooProblem):
        def __init__(self):
            super().__init__(n_var=knots * m, n_obj=1, xl=np.tile(p.u_low, knots), xu=np.tile(p.u_high, knots))

        def _evaluate(self, Z, out, *args, **kwargs):
            out["F"] = cost_of(Z)[:, None]

    seed = int(rng.integers(0, 2**31 - 1))
    res = minimize(_P(), DE(pop_size=pop_size), ("n_gen", int(generations)), seed=seed, verbose=False)
    pop = res.pop.get("X")
    F = res.pop.get("F")[:, 0]
    order = np.argsort(F)[:n_out]
    return expand(pop[order])


_LQR_CACHE: "weakref.WeakKeyDictionary" = weakref.WeakKeyDictionary()


def goal_lqr_gain(env, problem, iterations: int = 2000) -> np.ndarray:
    """Cached per env (and ``problem.convexify``; the gain does not depend on the horizon): see
    ``_goal_lqr_gain``."""
    key = (bool(problem.convexify), int(iterations))
    per_env = _LQR_CACHE.setdefault(env, {})
    if key not in per_env:
        per_env[key] = _goal_lqr_gain(env, problem, iterations)
    return per_env[key].copy()


def _goal_lqr_gain(env, problem, iterations: int = 2000) -> np.ndarray:
    """Infinite-horizon LQR gain (m, n) of the linearisation at (goal, goal action), with the
    (PSD-projected) reward Hessian there plus 1e-6 of its scale as Q, R (the chapter 5 costs are
    flat at the goal: the pendulum's cos-angle term is quartic)."""
    xg = problem.goal[None]
    ug = np.clip(np.asarray(env.goal_action, dtype=np.float64), problem.u_low, problem.u_high)[None]
    X = np.stack([xg, problem.step(xg, ug)], axis=1)
    D = problem.derivatives(X, ug[:, None, :])
    A, B = D.A[0, 0], D.Bu[0, 0]
    Q, R = D.cxx[0, 0], D.cuu[0, 0]
    s = 1e-6 * (1.0 + max(np.abs(Q).max(), np.abs(R).max()))
    Q = Q + s * np.diag(1.0 / problem.span ** 2)
    R = R + s * np.eye(problem.m)
    P = Q.copy()
    K = np.zeros((problem.m, problem.n))
    for _ in range(iterations):
        K = np.linalg.solve(R + B.T @ P @ B, B.T @ P @ A)
        Pn = Q + A.T @ P @ (A - B @ K)
        Pn = 0.5 * (Pn + Pn.T)
        if not np.all(np.isfinite(Pn)):
            return np.zeros((problem.m, problem.n))
        if np.abs(Pn - P).max() <= 1e-12 * (1.0 + np.abs(P).max()):
            P = Pn
            break
        P = Pn
    return K


def lqr_rollout(env, problem, x0: np.ndarray, N: int, U: np.ndarray | None = None) -> np.ndarray:
    """(N, m) controls: ``U`` (if given) continued by the goal LQR feedback
    u = u_goal - K (x - x_goal), clipped, in closed loop from x0 (a shorter solution extended so
    that the warm start stays at the goal; or, without ``U``, the ``lqr`` start)."""
    return lqr_rollouts(env, problem, np.asarray(x0, dtype=np.float64).reshape(1, -1), N,
                        None if U is None else [U])[0]


def lqr_rollouts(env, problem, x0s: np.ndarray, N: int, Us=None, kernel: str | None = None,
                 _kern=None) -> np.ndarray:
    """``lqr_rollout`` of several initial states at once: x0s (J, n), ``Us`` None or J arrays
    (N_j, m) of any lengths -> (J, N, m). One batched step per time step instead of one Python
    loop per state; every row gets exactly the numbers of its own ``lqr_rollout`` (the steps
    are row-wise, and the feedback is an explicit sum rather than a matmul, whose last bits
    depend on the batch size). ``kernel`` (default: the problem's): ``numba`` runs the compiled
    loop of ``esrl.trajopt.kernels.rollout_kernels`` where it exists (the same numbers)."""
    x = np.array(np.atleast_2d(x0s), dtype=np.float64)
    J, m = len(x), problem.m
    Us = [np.zeros((0, m))] * J if Us is None else [np.asarray(U, dtype=np.float64)[:N] for U in Us]
    lens = np.array([len(U) for U in Us], dtype=int)
    out = np.empty((J, N, m))
    for j, U in enumerate(Us):
        out[j, :len(U)] = U
    K = goal_lqr_gain(env, problem)
    ug = np.clip(np.asarray(env.goal_action, dtype=np.float64), problem.u_low, problem.u_high)
    from esrl.trajopt import kernels

    kern = _kern
    if kern is None and kernels.use_numba(getattr(problem, "kernel", "numpy") if kernel is None else kernel):
        kern = kernels.rollout_kernels(problem)
    if kern is not None and J and N:
        kern.lqr(x, out, lens, K, ug, problem.u_low, problem.u_high, problem.goal, problem.wrap_mask)
        return out
    for k in range(N):
        given = k < lens
        if not given.all():  # the LQR feedback where U has run out
            d = env.state_difference(x, problem.goal)
            fb = (d[:, None, :] * K[None]).sum(axis=2)  # (J, m) = d @ K.T
            u = np.clip(ug - fb, problem.u_low, problem.u_high)
            out[~given, k] = u[~given]
        if k < N - 1:
            x = problem.step(x, out[:, k])
    return out


def policy_rollout(env, problem, x0: np.ndarray, N: int, rng: np.random.Generator | None = None) -> np.ndarray:
    """(N, m) controls of ``env.guide_action`` in closed loop from x0 on the problem's step; with
    ``rng``, every nonzero gain of the guide (``env.GUIDE``) scaled by a random factor in
    [e^-0.5, e^0.5] (the ``policy`` kind of the cycled starts: a perturbed guide for retries). The
    zero gains (the drone's glide and full_thrust, off) stay off and draw nothing from ``rng``, so
    the starts after this one are the same as before those gains existed."""
    gains = None
    if rng is not None:
        base = dict(getattr(env, "GUIDE", {}))
        gains = {k: v * float(np.exp(rng.uniform(-0.5, 0.5))) for k, v in base.items() if v != 0}
    x = np.asarray(x0, dtype=np.float64).reshape(1, -1)
    U = np.empty((N, problem.m))
    for k in range(N):
        u = env.guide_action(x) if gains is None else env.guide_action(x, gains=gains)
        u = np.clip(u, problem.u_low, problem.u_high)
        U[k] = u[0]
        x = problem.step(x, u)
    return U


def lqr_start_used(env, n_starts: int, kinds, include_zero: bool = True) -> bool:
    """Whether ``initial_guesses`` (with ``problem`` and ``x0``) includes the ``lqr`` start: it
    comes after the guide rollout and the zero start, if there is room left."""
    before = int(hasattr(env, "guide_action") and include_zero) + int("zero" in kinds and include_zero)
    return "lqr" in kinds and before < n_starts


def initial_guesses(env, N: int, n_starts: int, kinds, rng: np.random.Generator, *, problem=None,
                    x0: np.ndarray | None = None, include_zero: bool = True,
                    lqr: np.ndarray | None = None) -> np.ndarray:
    """(n_starts, N, m) guesses. For an env with a guide controller (``env.guide_action``) its
    closed-loop rollout comes first (with ``include_zero``, i.e. on a first attempt); then ``zero``
    (if listed and ``include_zero``), ``lqr`` (if listed; needs ``problem`` and ``x0``), and the
    other kinds are cycled (``policy``: a guide with perturbed gains; ``pymoo`` needs ``problem``
    and ``x0``). ``lqr``: the ``lqr`` start of x0 if the caller has it already (``lqr_rollouts``
    of a whole batch)."""
    kinds = check_kinds(kinds)
    out: list[np.ndarray] = []
    if hasattr(env, "guide_action") and problem is not None and x0 is not None and n_starts > 0 and include_zero:
        out.append(policy_rollout(env, problem, x0, N))
    if "zero" in kinds and include_zero and len(out) < n_starts:
        out.append(zero_guess(env, N))
    if "lqr" in kinds and problem is not None and x0 is not None and len(out) < n_starts:
        out.append(lqr_rollout(env, problem, x0, N) if lqr is None else lqr)
    guided = hasattr(env, "guide_action") and problem is not None and x0 is not None
    cyc = [k for k in kinds if k not in ("zero", "lqr") and (k != "policy" or guided)] or ["zero"]
    if "pymoo" in cyc and problem is not None and x0 is not None:
        n_moo = max(1, (n_starts - len(out)) // len(cyc))
        out.extend(pymoo_guesses(problem, x0, n_moo, rng))
        cyc = [k for k in cyc if k != "pymoo"] or ["bang"]
    else:
        cyc = [k for k in cyc if k != "pymoo"] or ["bang"]
    i = 0
    while len(out) < n_starts:
        kind = cyc[i % len(cyc)]
        i += 1
        if kind == "bang":
            out.append(bang_guess(env, N, rng))
        elif kind == "smooth":
            out.append(smooth_guess(env, N, rng))
        elif kind == "policy":
            out.append(policy_rollout(env, problem, x0, N, rng))
        else:
            out.append(zero_guess(env, N))
    return np.stack(out[:n_starts]) if n_starts > 0 else np.zeros((0, N, env.n_actions))
