"""The discrete-time trajectory optimisation problem (5.2) of one env, batched.

    min_{u_0..u_{N-1}}  J = sum_{k=0}^{N-1} c(x_k, u_k, x_{k+1}),   c = -rho   (>= 0)
    s.t.  x_{k+1} = f(x_k, u_k)                  the env's RK4 step (exact derivatives)
          u_low <= u_k <= u_high                 hard (box-QP in the backward pass)
          x_low <= x_k <= x_high, k = 1..N       non-wrapped dims (augmented Lagrangian)
          x_N = x_des                            within ``goal_tol`` (augmented Lagrangian)

(5.2) also sums the stage k = N; with x_N = x_des and u_N = the goal action that term is 0
(rewards are 0 exactly at the goal), so it is left out.

Dynamics. ``step`` is ``env.integrate`` (RK4 over dt) followed by ``env.post_step`` (magman rail
stops, drone crash freeze) *without* angle wrapping: wrapped dims (the pendulum angle) stay
continuous inside the optimiser, the goal residual and the costs take them the short way round
(the rewards use cos / wrap_angle), and trajectories are wrapped when they are stored. The
Jacobians are ``env.symbolic.step_with_jacobians(X, U, "rk4")`` (exact chain rule through the RK4
stages), corrected where ``post_step`` changed the raw step: a dim held at a rail stop or set to
zero has zero derivative, a frozen dim (x_{k+1} = x_k) has the identity row.

Costs. ``c = -rho`` with the gradients of ``env.symbolic.reward_gradients`` and the Hessian of
the env's sympy reward (compiled here). Rewards that depend on x_{k+1} are chained through the
dynamics (Gauss-Newton: the second derivatives of f are left out). The stage Hessian
[[c_xx, c_xu], [c_ux, c_uu]] is projected onto the positive semidefinite cone (eigenvalues
clipped at 0) when ``convexify`` is on: the pendulum's cos-angle cost is concave near the hanging
position and its Hessian would otherwise make the Riccati recursion indefinite.

Constraints are scaled by the state box: residuals are (x - bound) / (high - low), so one
tolerance means the same fraction of the box in every dim.
"""
from __future__ import annotations

import weakref
from dataclasses import dataclass

import numpy as np

from esrl.envs.base import Env, wrap_angle

_HESS_CACHE: "weakref.WeakKeyDictionary" = weakref.WeakKeyDictionary()


_STEP_CACHE: "weakref.WeakKeyDictionary" = weakref.WeakKeyDictionary()


def fused_step(env, max_states: int = 6, max_ops: int = 80):
    """The raw RK4 step compiled from the sympy model into one numpy function of the rows
    (x_0..x_{n-1}, u_0..u_{m-1}) -> list of n rows (about half the numpy calls of stage-wise
    RK4 for small systems); None for envs with more than ``max_states`` states or an RK4
    expression of more than ``max_ops`` operations (stage-wise ``dynamics_t`` is then faster)."""
    if env.n_states > max_states:
        return None
    try:
        return _STEP_CACHE[env]
    except KeyError:
        pass
    import sympy

    S = env.symbolic
    f = None
    # the composed RK4 expression grows with the dynamics (the magman's coil forces: ~190
    # operations after cse, twice as slow as four stage-wise dynamics_t calls); keep it only
    # when it is small. Decided from the expression alone, so the choice is deterministic.
    subs, red = sympy.cse(list(S.rk4_step))
    ops = sum(sympy.count_ops(e) for _, e in subs) + sum(sympy.count_ops(e) for e in red)
    if ops <= max_ops or type(env).dynamics_t is Env.dynamics_t:
        f = sympy.lambdify(list(S.x) + list(S.u), list(S.rk4_step), modules="numpy", cse=True)
    _STEP_CACHE[env] = f
    return f


_JAC_CACHE: "weakref.WeakKeyDictionary" = weakref.WeakKeyDictionary()


def fused_step_jacobians(env, max_states: int = 6):
    """The raw RK4 step and its exact Jacobians (d/dx, d/du by sympy differentiation of the
    composed RK4 stages) compiled into one numpy function of the rows (x_0..x_{n-1},
    u_0..u_{m-1}) -> [x_next rows (n), df/dx rows (n*n, row-major), df/du rows (n*m)] (shared
    subexpressions; constant entries come back as numbers); None for envs with more than
    ``max_states`` states (the expressions grow too large) -- they use
    ``env.symbolic.step_with_jacobians``. Cached per env."""
    if env.n_states > max_states:
        return None
    try:
        return _JAC_CACHE[env]
    except KeyError:
        pass
    import sympy

    S = env.symbolic
    f = sympy.Matrix(S.rk4_step)
    exprs = list(f) + list(f.jacobian(S.x)) + list(f.jacobian(S.u))
    fun = sympy.lambdify(list(S.x) + list(S.u), exprs, modules="numpy", cse=True)
    _JAC_CACHE[env] = fun
    return fun


def _reward_hessian(env):
    """Compiled Hessian of rho w.r.t. z = (x, u, xn): (B, 2n+m, 2n+m); cached per env."""
    try:
        return _HESS_CACHE[env]
    except (KeyError, TypeError):
        pass
    import sympy

    from esrl.envs.symbolic import Batched

    S = env.symbolic
    z = list(S.x) + list(S.u) + list(S.xn)
    H = sympy.hessian(S.reward_expr, z)
    uses_next = any(s in S.reward_expr.free_symbols for s in S.xn)
    out = (Batched(list(H), z, (len(z), len(z))), uses_next)
    try:
        _HESS_CACHE[env] = out
    except TypeError:  # pragma: no cover - envs are weak-referenceable
        pass
    return out


@dataclass
class StageDerivatives:
    """Derivatives of the stage costs along a batch of trajectories, k = 0..N-1."""

    A: np.ndarray  # (B, N, n, n) df/dx
    Bu: np.ndarray  # (B, N, n, m) df/du
    c: np.ndarray  # (B, N) stage costs -rho
    cx: np.ndarray  # (B, N, n)
    cu: np.ndarray  # (B, N, m)
    cxx: np.ndarray  # (B, N, n, n)
    cuu: np.ndarray  # (B, N, m, m)
    cux: np.ndarray  # (B, N, m, n)


class Problem:
    """Problem (5.2) of ``env`` with horizon ``N``; every method is batched over trajectories."""

    def __init__(self, env, N: int, *, convexify: bool = True, state_constraints: bool = True,
                 fused: bool = True, terminal: str = "goal", state_dims=None, post_step: bool = True,
                 kernel: str = "auto"):
        if int(N) < 1:
            raise ValueError(f"horizon N = {N} is invalid: must be >= 1")
        if terminal not in ("goal", "free"):
            raise ValueError(f"terminal = {terminal!r} is invalid: 'goal' (x_N = x_des) or 'free'")
        self.env = env
        self.N = int(N)
        self.terminal = terminal
        self.n, self.m = env.n_states, env.n_actions
        self.convexify = bool(convexify)
        self.u_low = np.asarray(env.action_low, dtype=np.float64)
        self.u_high = np.asarray(env.action_high, dtype=np.float64)
        lo = np.asarray(env.state_low, dtype=np.float64)
        hi = np.asarray(env.state_high, dtype=np.float64)
        self.x_low, self.x_high = lo, hi
        self.span = np.where(hi > lo, hi - lo, 1.0)
        self.goal = np.asarray(env.goal, dtype=np.float64)
        self.wrap_mask = np.asarray(env.wrap_mask, dtype=bool)
        # Box constraints on the non-wrapped dims with finite bounds.
        # ``state_dims``: constrain only these dims (None: all of them)
        eligible = ~self.wrap_mask & np.isfinite(lo) & np.isfinite(hi) & (hi > lo)
        if state_dims is not None:
            chosen = np.zeros(self.n, dtype=bool)
            chosen[np.asarray(list(state_dims), dtype=int)] = True
            eligible &= chosen
        self.box_dims = np.nonzero(eligible)[0] if state_constraints else np.zeros(0, dtype=int)
        self.n_box = 2 * len(self.box_dims)
        # post_step=False: the smooth model without the env's post_step (see TrajOptConfig)
        self._custom_post = bool(post_step) and type(env).post_step is not Env.post_step
        self._fast = type(env).dynamics_t is not Env.dynamics_t and env.config.substeps >= 1
        self._h = env.dt / env.config.substeps
        # an env's own RK4 on the transposed layout (the drone's: same numbers as env.integrate)
        self._integrate_t = getattr(env, "integrate_t", None)
        self._post_t = getattr(env, "post_step_t", None) if not self.wrap_mask.any() else None
        self._fused = fused_step(env) if fused else None
        self._fused_jac = fused_step_jacobians(env) if fused else None
        # ``kernel`` (SolverConfig.kernel): the compiled sympy functions of esrl.trajopt.kernels
        # for the Jacobians and reward derivatives (bit-identical; numpy where they do not apply)
        from esrl.trajopt.kernels import check_kernel

        self.kernel = check_kernel(kernel)
        self._row_kernels = None

    def row_kernels(self) -> dict:
        """{"jac", "grad", "hess"}: (RowKernel or None, output row indices) of the fused RK4
        Jacobians, the reward gradients and the reward Hessian (``esrl.trajopt.kernels``); all
        None with ``kernel = numpy``, without numba, or with ``auto`` for an env without a
        compiled forward pass."""
        if self._row_kernels is None:
            from esrl.trajopt import kernels

            out = {"jac": (None, None), "grad": (None, None), "hess": (None, None)}
            # auto: only for the small smooth systems whose forward pass is compiled (the
            # pendulum), where the numpy call overhead dominates; elsewhere (magman, drone) the
            # compilation (~2 s per process) would cost more than it saves. numba: always
            if kernels.use_numba(self.kernel) and (self.kernel == "numba" or kernels.forward_kernel(self) is not None):
                out = _row_kernels_of(self)
            self._row_kernels = out
        return self._row_kernels

    # --- dynamics ------------------------------------------------------------------------------
    def _post(self, X: np.ndarray, raw: np.ndarray) -> np.ndarray:
        if not self._custom_post:
            return raw
        post = np.array(self.env.post_step(X, raw), dtype=np.float64, copy=True)
        if self.wrap_mask.any():
            post[:, self.wrap_mask] = raw[:, self.wrap_mask]
        return post

    def step(self, X: np.ndarray, U: np.ndarray) -> np.ndarray:
        """x_{k+1} (B, n): RK4 + post_step, angles not wrapped."""
        return self._post(X, self.env.integrate(X, U))

    def step_t_into(self, xt: np.ndarray, ut: np.ndarray, out: np.ndarray) -> None:
        """``step_t`` written into ``out`` (n, B) (the forward pass's preallocated rows)."""
        if self._fused is not None and not self._custom_post:
            for i, r in enumerate(self._fused(*xt, *ut)):
                out[i] = r
        else:
            out[...] = self.step_t(xt, ut)

    def step_t(self, xt: np.ndarray, ut: np.ndarray) -> np.ndarray:
        """The same step on transposed arrays: (n, B), (m, B) -> (n, B) contiguous."""
        if self._fused is not None:
            rows = self._fused(*xt, *ut)
            x = np.empty_like(xt)
            for i, r in enumerate(rows):
                x[i] = r
            if self._custom_post:
                x = np.ascontiguousarray(self._post(xt.T, x.T).T)
            return x
        if self._integrate_t is not None:
            x = self._integrate_t(xt, ut)
            if self._custom_post:
                if self._post_t is not None:
                    return self._post_t(xt, x)
                x = np.ascontiguousarray(self._post(xt.T, x.T).T)
            return x
        if not self._fast:
            return np.ascontiguousarray(self.step(xt.T, ut.T).T)
        f = self.env.dynamics_t
        h = self._h
        x = xt
        for _ in range(self.env.config.substeps):
            acc = f(x, ut)
            k = f(x + (0.5 * h) * acc, ut)
            acc += 2.0 * k
            k = f(x + (0.5 * h) * k, ut)
            acc += 2.0 * k
            acc += f(x + h * k, ut)
            acc *= h / 6.0
            acc += x
            x = acc
        if self._custom_post:
            x = np.ascontiguousarray(self._post(xt.T, x.T).T)
        return x

    def rollout_kernel(self):
        """The compiled rollouts of ``esrl.trajopt.kernels.rollout_kernels`` (bit-identical to the
        numpy loops) or None (``kernel = numpy``, no numba, or the env has no scalar dynamics)."""
        from esrl.trajopt import kernels

        return kernels.rollout_kernels(self) if kernels.use_numba(self.kernel) else None

    def rollout(self, x0: np.ndarray, U: np.ndarray) -> np.ndarray:
        """Open-loop rollout: x0 (B, n), U (B, N, m) -> X (B, N+1, n)."""
        rk = self.rollout_kernel()
        if rk is not None:
            return rk.rollout(x0, U)
        B, N = U.shape[:2]
        X = np.empty((B, N + 1, self.n))
        X[:, 0] = x0
        for k in range(N):
            X[:, k + 1] = self.step(X[:, k], U[:, k])
        return X

    def dynamics_jacobians(self, X: np.ndarray, U: np.ndarray, Xnext: np.ndarray):
        """(A (M, n, n), Bu (M, n, m)) at M = len(X) transitions; post_step corrections applied."""
        n, m = self.n, self.m
        if self._fused_jac is not None:
            M = len(X)
            out = np.empty((n + n * n + n * m, M))
            jk, jidx = self.row_kernels()["jac"]
            if jk is not None:
                jk(np.ascontiguousarray(np.concatenate([X, U], axis=1).T), out, jidx)
            else:
                rows = self._fused_jac(*np.ascontiguousarray(X.T), *np.ascontiguousarray(U.T))
                for i, r in enumerate(rows):
                    out[i] = r  # constants broadcast
            raw = out[:n].T
            A = np.ascontiguousarray(out[n:n + n * n].T).reshape(M, n, n)
            Bu = np.ascontiguousarray(out[n + n * n:].T).reshape(M, n, m)
        else:
            raw, A, Bu = self.env.symbolic.step_with_jacobians(X, U, "rk4")
            A = np.array(A, copy=True)
            Bu = np.array(Bu, copy=True)
        if self._custom_post:
            # which entries post_step changes, decided on this raw step itself: the caller's
            # Xnext may come from a differently compiled (fused) step and differ from raw in the
            # last bits everywhere, which must not read as "held at a rail stop"
            post = self._post(X, raw)
            changed = (post != raw) & ~self.wrap_mask
            if changed.any():
                b, d = np.nonzero(changed)
                A[b, d, :] = 0.0
                Bu[b, d, :] = 0.0
                frozen = post[b, d] == X[b, d]
                A[b[frozen], d[frozen], d[frozen]] = 1.0
        return A, Bu

    # --- costs ---------------------------------------------------------------------------------
    def stage_costs(self, X: np.ndarray, U: np.ndarray) -> np.ndarray:
        """c_k = -rho(x_k, u_k, x_{k+1}) (B, N) on a trajectory X (B, N+1, n)."""
        B, N = U.shape[:2]
        x = X[:, :-1].reshape(B * N, self.n)
        xn = X[:, 1:].reshape(B * N, self.n)
        r = self.env.reward(x, U.reshape(B * N, self.m), xn)
        return -np.asarray(r, dtype=np.float64).reshape(B, N)

    def derivatives(self, X: np.ndarray, U: np.ndarray) -> StageDerivatives:
        B, N = U.shape[:2]
        n, m = self.n, self.m
        M = B * N
        x = X[:, :-1].reshape(M, n)
        xn = X[:, 1:].reshape(M, n)
        u = U.reshape(M, m)
        A, Bu = self.dynamics_jacobians(x, u, xn)
        Hfun, uses_next = _reward_hessian(self.env)
        rk = self.row_kernels()
        if rk["grad"][0] is not None and rk["hess"][0] is not None:
            # the same functions compiled (Batched's layout: zero rows, the rest written by index)
            cols = np.ascontiguousarray(np.concatenate([x, u, xn], axis=1).T)
            G = _batched_rows(rk["grad"], self.env.symbolic._RG, cols)
            r, rx, ru, rxn = G[:, 0], G[:, 1:1 + n], G[:, 1 + n:1 + n + m], G[:, 1 + n + m:]
            H = -_batched_rows(rk["hess"], Hfun, cols)
        else:
            r, rx, ru, rxn = self.env.symbolic.reward_gradients(x, u, xn)
            H = -Hfun(*_columns(x, u, xn))  # cost Hessian over (x, u, xn)
        cx, cu = -rx, -ru
        ix, iu, ixn = slice(0, n), slice(n, n + m), slice(n + m, 2 * n + m)
        if uses_next:
            # chain x_{k+1} = f(x_k, u_k): Gauss-Newton (no second derivatives of f)
            cxn = -rxn
            cx = cx + np.einsum("bji,bj->bi", A, cxn)
            cu = cu + np.einsum("bji,bj->bi", Bu, cxn)
            Mz = np.zeros((M, 2 * n + m, n + m))
            Mz[:, :n + m, :] = np.eye(n + m)
            Mz[:, ixn, :n] = A
            Mz[:, ixn, n:] = Bu
            Hs = np.einsum("bki,bkl,blj->bij", Mz, H, Mz)
        else:
            Hs = H[:, :n + m, :n + m]
        if self.convexify:
            Hs = psd_project(Hs)
        return StageDerivatives(
            A=A.reshape(B, N, n, n), Bu=Bu.reshape(B, N, n, m), c=-r.reshape(B, N),
            cx=cx.reshape(B, N, n), cu=cu.reshape(B, N, m),
            cxx=np.ascontiguousarray(Hs[:, ix, ix]).reshape(B, N, n, n),
            cuu=np.ascontiguousarray(Hs[:, iu, iu]).reshape(B, N, m, m),
            cux=np.ascontiguousarray(Hs[:, iu, ix]).reshape(B, N, m, n))

    # --- constraints ---------------------------------------------------------------------------
    def goal_residual(self, xN: np.ndarray) -> np.ndarray:
        """h = (x_N - x_des) / span, wrapped dims the short way round: (B, n)."""
        d = np.asarray(xN, dtype=np.float64) - self.goal
        if self.wrap_mask.any():
            d[..., self.wrap_mask] = wrap_angle(d[..., self.wrap_mask])
        return d / self.span

    def terminal_residual(self, xN: np.ndarray) -> np.ndarray:
        """The equality residual the solver drives to 0: ``goal_residual`` (terminal="goal") or
        zeros (terminal="free": no terminal condition)."""
        h = self.goal_residual(xN)
        return h if self.terminal == "goal" else np.zeros_like(h)

    def box_residual(self, X: np.ndarray) -> np.ndarray:
        """g <= 0 form of the state box, (..., 2 * n_box_dims): [(lo - x)/span, (x - hi)/span]."""
        xb = X[..., self.box_dims]
        sp = self.span[self.box_dims]
        return np.concatenate([(self.x_low[self.box_dims] - xb) / sp, (xb - self.x_high[self.box_dims]) / sp], axis=-1)

    def box_gradient_signs(self) -> tuple[np.ndarray, np.ndarray]:
        """(dims (2*nb,), dg/dx values (2*nb,)) of the box residual: each row depends on one dim."""
        sp = self.span[self.box_dims]
        return np.concatenate([self.box_dims, self.box_dims]), np.concatenate([-1.0 / sp, 1.0 / sp])

    def wrap_states(self, X: np.ndarray) -> np.ndarray:
        X = np.array(X, dtype=np.float64, copy=True)
        if self.wrap_mask.any():
            X[..., self.wrap_mask] = wrap_angle(X[..., self.wrap_mask])
        return X


_ROWK_CACHE: "weakref.WeakKeyDictionary" = weakref.WeakKeyDictionary()


def _row_kernels_of(problem) -> dict:
    """``Problem.row_kernels`` of an env (cached per env: the functions depend on the env only)."""
    from esrl.trajopt import kernels

    env = problem.env
    try:
        return _ROWK_CACHE[env]
    except KeyError:
        pass
    n, m = problem.n, problem.m
    pts = kernels.check_points(problem)  # (n + m, M)
    nxt = kernels.check_points(problem, seed=54321)[:n]
    pts3 = np.ascontiguousarray(np.concatenate([pts, nxt]))  # (x, u, xn)
    out = {"jac": (None, None), "grad": (None, None), "hess": (None, None)}
    if problem._fused_jac is not None:
        jk = kernels.row_kernel(problem._fused_jac, n + m, pts)
        out["jac"] = (jk, np.arange(n + n * n + n * m)) if jk is not None else (None, None)
    RG = env.symbolic._RG
    Hfun, _ = _reward_hessian(env)
    for name, bt in (("grad", RG), ("hess", Hfun)):
        if bt._f is not None:
            k = kernels.row_kernel(bt._f, 2 * n + m, pts3)
            if k is not None:
                out[name] = (k, np.asarray(bt.nonzero, dtype=np.int64))
    _ROWK_CACHE[env] = out
    return out


def _batched_rows(kern_idx, batched, cols: np.ndarray) -> np.ndarray:
    """``batched(*cols)`` (esrl.envs.symbolic.Batched) by its compiled RowKernel: (M, *shape)."""
    kern, idx = kern_idx
    M = cols.shape[1]
    out = np.zeros((batched.size, M))
    kern(cols, out, idx)
    return np.ascontiguousarray(out.T).reshape((M,) + batched.shape)


def _columns(*arrays: np.ndarray) -> list[np.ndarray]:
    cols = []
    for a in arrays:
        cols.extend(np.ascontiguousarray(np.atleast_2d(a).T))
    return cols


def psd_project(H: np.ndarray, floor: float = 0.0) -> np.ndarray:
    """Symmetric (B, d, d) -> nearest PSD matrices (eigenvalues clipped at ``floor``)."""
    H = 0.5 * (H + np.swapaxes(H, -1, -2))
    d = H.shape[-1]
    if d == 1:
        return np.maximum(H, floor)
    # only decompose the matrices that need it
    w_diag = np.einsum("bii->bi", H)
    need = np.ones(len(H), dtype=bool)
    if d <= 64:
        # diagonally dominant with non-negative diagonal -> PSD already
        off = np.abs(H).sum(axis=-1) - np.abs(w_diag)
        need = ~np.all(w_diag - off >= floor, axis=-1)
        # diagonal matrices (separable costs: the chapter 5 rewards): clip the diagonal
        diag = need & np.all(off == 0.0, axis=-1)
        if diag.any():
            H = H.copy()
            di = np.arange(d)
            H[np.nonzero(diag)[0][:, None], di, di] = np.maximum(w_diag[diag], floor)
            need &= ~diag
    if need.any():
        w, V = np.linalg.eigh(H[need])
        w = np.maximum(w, floor)
        H = H.copy()
        H[need] = np.einsum("bij,bj,bkj->bik", V, w, V)
    return H
