"""Box-constrained iLQR (Tassa, Mansard & Todorov 2014) with an augmented Lagrangian, batched.

Inner solver (per trajectory of the batch, all trajectories advanced together):

* backward pass: Riccati recursion of the quadratic model of the (augmented) cost around the
  current trajectory, with exact first derivatives of the RK4 step (``env.symbolic``), the exact
  (PSD-projected) Hessian of the stage cost and the Gauss-Newton model of the dynamics (iLQR: no
  second derivatives of f). The control subproblem of every step,
  min 0.5 du' Q_uu du + Q_u' du  s.t.  u_low <= u + du <= u_high,
  is the box QP of box-DDP, solved by projected Newton (closed form for one action); the
  feedback gain is zero on the clamped controls. Regularisation mu (Levenberg-Marquardt on
  V_xx: Q_uu + mu f_u' f_u, Q_ux + mu f_u' f_x) is raised after a rejected step, lowered after
  an accepted one.
* forward pass: closed-loop rollouts u = clip(u_bar + alpha k + K (x - x_bar)) of the true step
  for all line-search steps alpha at once (parallel line search); the alpha with the lowest
  augmented cost is taken if it decreases the cost.

Constraints (``problem``): the terminal goal condition h(x_N) = 0 (scaled residual) and the state
box g(x_k) <= 0 are handled by an augmented Lagrangian (method of multipliers). When the inner
solver has converged for a trajectory, its multipliers are updated (nu += rho h,
lambda = max(0, lambda + rho g)); the penalty rho grows by ``rho_growth`` whenever the violation
has not dropped below a quarter of its previous value. A trajectory stops with status

* ``ok``: inner solver converged, |h|_inf <= goal_tol and box violation <= box_tol;
* ``goal_not_reached`` / ``state_violation``: converged but the constraint is still violated
  after ``max_outer`` updates or with rho at ``rho_max`` (e.g. a horizon too short);
* ``not_converged``: ``max_iterations`` inner iterations used up;
* ``nonfinite``: the rollout produced NaN or inf;
* ``pruned``: another start of the same initial state finished ok at a lower cost (``solve``'s
  ``group`` / ``prune_factor``).

Nothing here decides that a failed solve is "optimal": callers look at ``status``.
"""
from __future__ import annotations

import logging
from dataclasses import dataclass, field

import numpy as np

from esrl.registry import ConfigError
from esrl.trajopt.kernels import backward_m1, check_kernel, forward_kernel, use_numba
from esrl.trajopt.problem import Problem

log = logging.getLogger(__name__)
TRACE = 5  # logging level of the per-iteration trace of ``solve`` (below DEBUG)

STATUSES = ("ok", "goal_not_reached", "state_violation", "not_converged", "nonfinite", "pruned")


@dataclass
class SolverConfig:
    """Settings of the box-iLQR / augmented-Lagrangian solver."""

    #: inner iterations (backward + forward pass) per trajectory, over all AL updates
    max_iterations: int = 300
    #: inner iterations between two multiplier updates (at most)
    max_inner: int = 60
    #: multiplier updates (outer AL iterations)
    max_outer: int = 20
    #: inner convergence: relative decrease of the augmented cost per iteration
    tol: float = 1e-7
    #: inner convergence: mean over steps of max_i |k_i| / (|u_i| + 1) (Tassa's tolGrad)
    tol_grad: float = 1e-5
    #: terminal condition |x_N - x_des|_inf / span <= goal_tol (state box span per dim)
    goal_tol: float = 1e-3
    #: state box violation max(0, x - high, low - x) / span <= box_tol
    box_tol: float = 1e-3
    #: initial AL penalty, times (1 + mean stage cost of the initial guess)
    rho_init: float = 10.0
    rho_growth: float = 10.0
    rho_max: float = 1e12
    #: line-search steps tried in parallel
    alphas: list[float] = field(default_factory=lambda: [1.0, 0.5, 0.25, 0.1, 0.03, 0.01, 0.001])
    mu_init: float = 0.0
    mu_min: float = 1e-4
    mu_max: float = 1e10
    mu_factor: float = 10.0
    #: the state box of x_1..x_{N-1} tightened by this fraction of its span, relaxed linearly to
    #: the plain box over the last ``box_margin_ramp`` steps (0: off). The drone: a trajectory
    #: may touch the ground (z = 0, the crash) only at its end, and the AL tolerance ``box_tol``
    #: would let it skim the ground at z = -box_tol
    box_margin: float = 0.0
    box_margin_ramp: int = 10
    #: inner convergence while the constraints are still violated (a multiplier update is due
    #: anyway): relative decrease below this (0: ``tol`` throughout; the strict ``tol`` always
    #: applies once the constraints hold)
    tol_early: float = 0.0
    #: an accepted line-search step shorter than this raises mu (0: off, every accepted step
    #: lowers mu)
    mu_small_step: float = 0.0
    #: give up (``goal_not_reached`` / ``state_violation``) after this many consecutive
    #: multiplier updates in which the violation fell by less than 1 % while the penalty rho was
    #: at least 1000 x its initial value (0: off, the thesis-style run to ``max_outer`` /
    #: ``rho_max``). Beyond the thesis; used by the reference-mode continuation solves
    #: (``TrajOptConfig.continuation_stall_updates``), where an infeasible horizon otherwise
    #: spends its last updates raising rho tenfold each without any change
    stall_updates: int = 0
    #: project the stage-cost Hessian onto the PSD cone
    convexify: bool = True
    #: projected-Newton iterations of the box QP (more than one action)
    qp_iterations: int = 30
    #: compiled numba kernels (esrl.trajopt.kernels): ``auto`` where they apply (the backward
    #: pass with one action; the forward pass, the RK4 Jacobians and reward derivatives with a
    #: fused sympy step and no ``post_step``; rollouts with ``env.scalar_dynamics``: in short the
    #: pendulum), numpy elsewhere or without numba; ``numba`` the same plus the derivative
    #: kernels of every env (an error without numba); ``numpy`` none. Same numbers bit for bit
    #: either way; compiled once per process on first use (~6 s for the pendulum). An
    #: implementation choice, not a thesis setting
    kernel: str = "auto"

    def __post_init__(self) -> None:
        if isinstance(self.stall_updates, bool) or int(self.stall_updates) != self.stall_updates or self.stall_updates < 0:
            raise ConfigError(f"solver.stall_updates = {self.stall_updates} is invalid: an integer >= 0 (0: off)")
        for name in ("max_iterations", "max_inner", "max_outer", "qp_iterations", "box_margin_ramp"):
            v = getattr(self, name)
            if isinstance(v, bool) or int(v) != v or v < 1:
                raise ConfigError(f"solver.{name} = {v} is invalid: must be an integer >= 1")
        for name in ("tol", "tol_grad", "goal_tol", "box_tol", "rho_init", "rho_max", "mu_max"):
            v = getattr(self, name)
            if not (np.isfinite(v) and v > 0):
                raise ConfigError(f"solver.{name} = {v} is invalid: must be a finite number > 0")
        if not (self.rho_growth > 1 and self.mu_factor > 1):
            raise ConfigError(f"solver.rho_growth = {self.rho_growth} and mu_factor = {self.mu_factor} "
                              f"are invalid: both must be > 1")
        if not (self.mu_init >= 0 and self.mu_min > 0):
            raise ConfigError(f"solver.mu_init = {self.mu_init} / mu_min = {self.mu_min} are invalid: "
                              f"need mu_init >= 0, mu_min > 0")
        if not (0 <= self.box_margin < 0.5):
            raise ConfigError(f"solver.box_margin = {self.box_margin} is invalid: must be in [0, 0.5)")
        if not (self.tol_early >= 0 and 0 <= self.mu_small_step <= 1):
            raise ConfigError(f"solver.tol_early = {self.tol_early} / mu_small_step = {self.mu_small_step} are "
                              f"invalid: need tol_early >= 0 and mu_small_step in [0, 1]")
        check_kernel(self.kernel)
        al = [float(a) for a in self.alphas]
        if not al or any(not (0 < a <= 1) for a in al):
            raise ConfigError(f"solver.alphas = {list(self.alphas)} is invalid: non-empty, each in (0, 1]")
        self.alphas = al


@dataclass
class SolveResult:
    """Batched result; index b is one trajectory."""

    X: np.ndarray  # (B, N+1, n) states (angles not wrapped)
    U: np.ndarray  # (B, N, m)
    cost: np.ndarray  # (B,) sum of stage costs -rho (the true objective, no penalties)
    status: np.ndarray  # (B,) str
    goal_error: np.ndarray  # (B,) |h|_inf
    box_violation: np.ndarray  # (B,)
    iterations: np.ndarray  # (B,) inner iterations
    outer: np.ndarray  # (B,) multiplier updates
    K: np.ndarray | None = None  # (B, N, m, n) last feedback gains

    @property
    def ok(self) -> np.ndarray:
        return self.status == "ok"


# --- box QP ------------------------------------------------------------------------------------
def box_qp(H: np.ndarray, g: np.ndarray, lo: np.ndarray, hi: np.ndarray, x0: np.ndarray | None = None,
           iterations: int = 30) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Batched min 0.5 x'Hx + g'x s.t. lo <= x <= hi by projected Newton (Tassa et al. 2014).

    H (B, m, m) positive definite, g, lo, hi (B, m). Returns (x, free mask, H_free) where H_free
    is H with the clamped rows/columns replaced by the identity (so H_free^-1 applied to a
    right-hand side that is zero on the clamped rows gives the free-subspace Newton solution).
    """
    B, m = g.shape
    if m == 1:
        x = np.clip(-g / H[:, :, 0], lo, hi)
        free = (x > lo) & (x < hi)
        Hf = np.where(free[:, :, None], H, 1.0)
        return x, free, Hf
    eye = np.broadcast_to(np.eye(m), (B, m, m))
    x = np.clip(np.zeros_like(g) if x0 is None else x0, lo, hi)
    ts = 0.5 ** np.arange(12)

    def obj(z):
        return 0.5 * np.einsum("bi,bij,bj->b", z, H, z) + np.einsum("bi,bi->b", g, z)

    active = np.ones(B, dtype=bool)
    for _ in range(int(iterations)):
        grad = g + np.einsum("bij,bj->bi", H, x)
        clamped = ((x <= lo) & (grad > 0)) | ((x >= hi) & (grad < 0))
        free = ~clamped
        gf = np.where(free, grad, 0.0)
        active &= np.abs(gf).max(axis=1) > 1e-10 * (1.0 + np.abs(g).max(axis=1))
        if not active.any():
            break
        ff = free[:, :, None] & free[:, None, :]
        Hf = np.where(ff, H, eye)
        step = -np.linalg.solve(Hf, gf[:, :, None])[:, :, 0]
        step[~active] = 0.0
        f0 = obj(x)
        # Armijo on the projected path, all step sizes at once
        cand = np.clip(x[:, None, :] + ts[None, :, None] * step[:, None, :], lo[:, None, :], hi[:, None, :])
        fc = 0.5 * np.einsum("bti,bij,btj->bt", cand, H, cand) + np.einsum("bi,bti->bt", g, cand)
        dec = np.einsum("bi,bti->bt", grad, cand - x[:, None, :])
        okm = fc <= f0[:, None] + 0.1 * dec + 1e-14 * np.abs(f0[:, None])
        first = np.where(okm.any(axis=1), okm.argmax(axis=1), -1)
        upd = active & (first >= 0)
        x = np.where(upd[:, None], cand[np.arange(B), np.maximum(first, 0)], x)
        active &= first >= 0
    grad = g + np.einsum("bij,bj->bi", H, x)
    clamped = ((x <= lo) & (grad > 0)) | ((x >= hi) & (grad < 0))
    free = ~clamped
    Hf = np.where(free[:, :, None] & free[:, None, :], H, eye)
    return x, free, Hf


_PATTERNS: dict[int, np.ndarray] = {}


def box_qp_enum(H: np.ndarray, g: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The box QP of ``box_qp`` for a few actions (m <= 4) by enumerating the 3^m active sets:
    for every pattern (each action at its lower bound, free, or at its upper bound) the free
    actions solve H_FF x_F = -(g_F + H_FC x_C) (all patterns of all trajectories in one batched
    ``np.linalg.solve``); the optimum is the feasible candidate with the lowest objective (the
    QP is strictly convex, so it is one of them). A fixed number of numpy calls instead of the
    projected-Newton loop. Same returns as ``box_qp``."""
    import itertools

    B, m = g.shape
    P = _PATTERNS.get(m)
    if P is None:
        P = _PATTERNS[m] = np.array(list(itertools.product((1, 0, 2), repeat=m)), dtype=np.int8)
    fixed = P != 1  # (C, m)
    bound = np.where(P[None] == 0, lo[:, None, :], hi[:, None, :])  # (B, C, m)
    eye = np.eye(m)
    M = np.where(fixed[None, :, :, None], eye, H[:, None])  # (B, C, m, m)
    rhs = np.where(fixed[None], bound, -g[:, None, :])
    with np.errstate(invalid="ignore", over="ignore"):
        try:
            x = np.linalg.solve(M, rhs[..., None])[..., 0]  # (B, C, m)
        except np.linalg.LinAlgError:
            return box_qp(H, g, lo, hi)
        slack = 1e-12 * (1.0 + np.maximum(np.abs(lo), np.abs(hi)))[:, None, :]
        feas = np.all((x >= lo[:, None, :] - slack) & (x <= hi[:, None, :] + slack), axis=2)
        obj = 0.5 * np.einsum("bci,bij,bcj->bc", x, H, x) + np.einsum("bi,bci->bc", g, x)
    obj = np.where(feas & np.isfinite(obj), obj, np.inf)
    j = np.argmin(obj, axis=1)
    xs = np.clip(x[np.arange(B), j], lo, hi)
    free = ~fixed[j]
    Hf = np.where(free[:, :, None] & free[:, None, :], H, eye)
    return xs, free, Hf


def box_qp_active_set(H: np.ndarray, g: np.ndarray, lo: np.ndarray, hi: np.ndarray,
                      x0: np.ndarray | None = None, pdas_iterations: int = 3) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The box QP of ``box_qp`` for a few actions: guess the active set from ``x0`` (the previous
    iterate; which actions sit at which bound), solve the equality QP of that guess for every
    trajectory at once and accept it where the KKT conditions hold (feasible; gradient pointing
    out of the box on the clamped actions): then it is the optimum of the convex QP. The rest
    (the active set changed) are solved by ``box_qp_enum``. Same returns as ``box_qp``."""
    B, m = g.shape
    eye = np.eye(m)
    xg = np.zeros_like(g) if x0 is None else np.clip(x0, lo, hi)
    span = np.maximum(hi - lo, 1e-300)
    at_lo = xg <= lo + 1e-12 * span
    at_hi = ~at_lo & (xg >= hi - 1e-12 * span)
    fixed = at_lo | at_hi
    M = np.where(fixed[:, :, None], eye, H)
    rhs = np.where(at_lo, lo, np.where(at_hi, hi, -g))
    with np.errstate(invalid="ignore", over="ignore"):
        try:
            x = np.linalg.solve(M, rhs[..., None])[..., 0]
        except np.linalg.LinAlgError:
            return box_qp_enum(H, g, lo, hi)
        grad = g + np.einsum("bij,bj->bi", H, x)
        slack = np.broadcast_to(1e-12 * (1.0 + np.maximum(np.abs(lo), np.abs(hi))), g.shape)
        gtol = np.broadcast_to(1e-10 * (1.0 + np.abs(g).max(axis=1, keepdims=True)), g.shape)
        kkt = np.all((x >= lo - slack) & (x <= hi + slack) & ~(at_lo & (grad < -gtol)) & ~(at_hi & (grad > gtol)),
                     axis=1)
    # a few primal-dual active-set updates on the rest: clamp the actions that left the box,
    # free the clamped ones whose gradient points into it, re-solve
    for _ in range(pdas_iterations):
        bad = ~kkt
        if not bad.any():
            break
        xb, gb = x[bad], grad[bad]
        lo_b, hi_b = lo[bad], hi[bad]
        new_lo = (xb < lo_b - slack[bad]) | (at_lo[bad] & ~(gb < -gtol[bad]))
        new_hi = ~new_lo & ((xb > hi_b + slack[bad]) | (at_hi[bad] & ~(gb > gtol[bad])))
        at_lo[bad], at_hi[bad] = new_lo, new_hi
        fb = new_lo | new_hi
        fixed[bad] = fb
        Mb = np.where(fb[:, :, None], eye, H[bad])
        rb = np.where(new_lo, lo_b, np.where(new_hi, hi_b, -g[bad]))
        with np.errstate(invalid="ignore", over="ignore"):
            try:
                xn = np.linalg.solve(Mb, rb[..., None])[..., 0]
            except np.linalg.LinAlgError:
                break
            gn = g[bad] + np.einsum("bij,bj->bi", H[bad], xn)
            sb = slack[bad]
            ok = np.all((xn >= lo_b - sb) & (xn <= hi_b + sb) & ~(new_lo & (gn < -gtol[bad])) &
                        ~(new_hi & (gn > gtol[bad])), axis=1)
        x[bad], grad[bad] = xn, gn
        kkt[bad] = ok
    free = ~fixed
    x = np.clip(x, lo, hi)
    bad = ~kkt
    if bad.any():
        xb, fb, _ = box_qp_enum(H[bad], g[bad], lo[bad], hi[bad])
        x[bad] = xb
        free[bad] = fb
    Hf = np.where(free[:, :, None] & free[:, None, :], H, eye)
    return x, free, Hf


# --- the solver --------------------------------------------------------------------------------
class _AL:
    """Augmented-Lagrangian terms of one batch: multipliers and penalties per trajectory."""

    def __init__(self, problem: Problem, B: int, rho0: np.ndarray, live: np.ndarray | None = None,
                 margin: float = 0.0, ramp: int = 1, horizons: np.ndarray | None = None):
        p = problem
        self.p = p
        self.live = live  # (B, N) steps inside each trajectory's own horizon, or None (all)
        # box tightened by margin (fraction of the span) on x_1..x_N, relaxed linearly to 0 over the
        # last ``ramp`` steps of each trajectory's own horizon (x_N itself: the plain box)
        self.margin = None
        if margin > 0 and p.n_box:
            Nb = np.full(B, p.N) if horizons is None else np.asarray(horizons)
            k = np.arange(1, p.N + 1)[None, :]
            self.margin = margin * np.clip((Nb[:, None] - k) / max(int(ramp), 1), 0.0, 1.0)  # (B, N)
        self.nu = np.zeros((B, p.n))
        self.lam = np.zeros((B, p.N, p.n_box))
        self.rho = np.array(rho0, dtype=np.float64)  # (B,)
        dims, signs = p.box_gradient_signs()
        self.G = np.zeros((p.n_box, p.n))
        if p.n_box:
            self.G[np.arange(p.n_box), dims] = signs
        self.G2 = self.G ** 2
        self.inv_span = 1.0 / p.span

    def box(self, X, idx):
        """Box residual of x_1..x_N (len(idx), N, 2 nb); states past a trajectory's own horizon
        (frozen copies of its final state) count as strictly inside."""
        g = self.p.box_residual(X[:, 1:])
        if self.margin is not None:
            g = g + self.margin[idx][:, :, None]
        if self.live is not None:
            g = np.where(self.live[idx][:, :, None], g, -1.0)
        return g

    def objective(self, X, c, idx):
        """Augmented cost (len(idx),) of trajectories X (len(idx), N+1, n) with stage costs c."""
        p = self.p
        rho = self.rho[idx]
        J = c.sum(axis=1)
        if p.n_box:
            g = self.box(X, idx)
            lam = self.lam[idx]
            s = np.maximum(0.0, lam + rho[:, None, None] * g)
            J = J + ((s ** 2 - lam ** 2).sum(axis=(1, 2))) / (2.0 * rho)
        h = p.terminal_residual(X[:, -1])
        J = J + np.einsum("bi,bi->b", self.nu[idx], h) + 0.5 * rho * np.einsum("bi,bi->b", h, h)
        return J

    def add_derivatives(self, D, X, idx):
        """Add the AL gradient/Hessian on x_1..x_{N-1} to D; return (phi_x, phi_xx) at x_N."""
        p = self.p
        rho = self.rho[idx]
        Bn = len(idx)
        phi_x = np.zeros((Bn, p.n))
        phi_xx = np.zeros((Bn, p.n, p.n))
        if p.n_box:
            g = self.box(X, idx)
            s = np.maximum(0.0, self.lam[idx] + rho[:, None, None] * g)  # (B, N, nb)
            act = (s > 0) * rho[:, None, None]
            gx = s @ self.G  # (B, N, n)
            hx = act @ self.G2  # (B, N, n) diagonal
            D.cx[:, 1:] += gx[:, :-1]
            di = np.arange(p.n)
            D.cxx[:, 1:, di, di] += hx[:, :-1]
            phi_x += gx[:, -1]
            phi_xx[:, di, di] += hx[:, -1]
        h = p.terminal_residual(X[:, -1])
        phi_x += (self.nu[idx] + rho[:, None] * h) * self.inv_span
        di = np.arange(p.n)
        if p.terminal == "goal":
            phi_xx[:, di, di] += rho[:, None] * self.inv_span ** 2
        return phi_x, phi_xx


#: state dimension from which the backward pass runs on the batch-first matmul layout
#: (``_backward_mm``); smaller systems keep the broadcast layout of ``_backward`` (measured faster
#: there, and their results stay bit for bit as before)
MATMUL_STATES = 7


def _backward_mm(p: Problem, D, U, phi_x, phi_xx, mu, kprev, cfg: SolverConfig):
    """``_backward`` (same recursion, same returns) on batch-first (B, ., .) arrays with stacked
    matmuls: a step costs about 25 numpy calls whatever n is, where the broadcast layout of
    ``_backward`` forms (n, n, n + m, B) temporaries (the 12-state drone: 2,300 B doubles)."""
    B, N, m = U.shape
    n = p.n
    nz = n + m
    F = np.concatenate([D.A, D.Bu], axis=3)  # (B, N, n, nz)
    Ft = np.ascontiguousarray(F.transpose(0, 1, 3, 2))  # (B, N, nz, n)
    cz = np.concatenate([D.cx, D.cu], axis=2)  # (B, N, nz)
    czz = np.empty((B, N, nz, nz))
    czz[:, :, :n, :n] = D.cxx
    czz[:, :, n:, n:] = D.cuu
    czz[:, :, n:, :n] = D.cux
    czz[:, :, :n, n:] = D.cux.transpose(0, 1, 3, 2)
    use_mu = bool(np.any(mu > 0))
    if use_mu:
        R = mu[:, None, None, None] * (Ft[:, :, n:] @ F)  # mu f_u' [f_x f_u]: (B, N, m, nz)
    lo_all = p.u_low - U  # (B, N, m)
    hi_all = p.u_high - U
    k_all = np.empty((B, N, m))
    K_all = np.empty((B, N, m, n))
    Qu_all = np.empty((B, N, m))
    Quu_all = np.empty((B, N, m, m))
    Vx = np.array(phi_x, dtype=np.float64)  # (B, n)
    Vxx = np.array(phi_xx, dtype=np.float64)  # (B, n, n)
    eye_m = np.eye(m)
    for k in range(N - 1, -1, -1):
        Fk, Ftk = F[:, k], Ft[:, k]
        Qz = cz[:, k] + (Ftk @ Vx[:, :, None])[:, :, 0]  # (B, nz)
        Qzz = czz[:, k] + Ftk @ (Vxx @ Fk)  # (B, nz, nz)
        Qu = Qz[:, n:]
        Quu = Qzz[:, n:, n:]
        Qux = Qzz[:, n:, :n]
        if use_mu:
            Rk = R[:, k]
            Quu_r = Quu + Rk[:, :, n:]
            Qux_r = Qux + Rk[:, :, :n]
        else:
            Quu_r, Qux_r = Quu, Qux
        lo, hi = lo_all[:, k], hi_all[:, k]
        if m == 1:  # closed form, as in _backward
            h = np.maximum(Quu_r[:, :, 0], 1e-12)  # (B, 1)
            kq = np.minimum(np.maximum(-Qu / h, lo), hi)
            free = (kq > lo) & (kq < hi)
            K = Qux_r * (np.where(free, -1.0, 0.0) / h)[:, :, None]
        else:
            Hq = 0.5 * (Quu_r + Quu_r.transpose(0, 2, 1))
            dg = np.einsum("bii->bi", Hq)
            ridge = 1e-9 * np.abs(dg).max(axis=1) + 1e-12
            Hq = Hq + ridge[:, None, None] * eye_m
        if m == 1:
            pass
        elif m <= 4:
            kq, free, Hf = box_qp_active_set(Hq, Qu, lo, hi, kprev[:, k])
        else:
            kq, free, Hf = box_qp(Hq, Qu, lo, hi, kprev[:, k], cfg.qp_iterations)
        if m > 1:
            K = -np.linalg.solve(Hf, Qux_r * free[:, :, None])  # (B, m, n)
        k_all[:, k] = kq
        K_all[:, k] = K
        Qu_all[:, k] = Qu
        Quu_all[:, k] = Quu
        # V_x = Q_x + Q_xu k + K'(Q_u + Q_uu k);  V_xx = Q_xx + Q_xu K + K'(Q_ux + Q_uu K)
        Kt = K.transpose(0, 2, 1)
        Qxu = Qzz[:, :n, n:]
        Vx = Qz[:, :n] + (Qxu @ kq[:, :, None])[:, :, 0] + (Kt @ (Qu + (Quu @ kq[:, :, None])[:, :, 0])[:, :, None])[:, :, 0]
        Vxx = Qzz[:, :n, :n] + Qxu @ K + Kt @ (Qux + Quu @ K)
        Vxx = 0.5 * (Vxx + Vxx.transpose(0, 2, 1))
    dV = np.stack([(k_all * Qu_all).sum(axis=(1, 2)),
                   0.5 * np.einsum("bki,bkij,bkj->b", k_all, Quu_all, k_all)], axis=1)
    gn = np.mean(np.max(np.abs(k_all) / (np.abs(U) + 1.0), axis=2), axis=1)
    return k_all, K_all, dV, gn


def _backward(p: Problem, D, U, phi_x, phi_xx, mu, kprev, cfg: SolverConfig):
    """Riccati recursion with box QPs. Returns (k (B,N,m), K (B,N,m,n), dV (B, 2), gnorm (B,)).

    Written on z = (x, u): F = [f_x f_u], Q_z = c_z + F' V_x, Q_zz = c_zz + F' V_xx F, and the value
    update V_x = G'(Q_z + Q_zz e), V_xx = G' Q_zz G with G = [I; K], e = [0; k] (the same as
    Tassa's formulas; the regularised Q_uu, Q_ux are used only for the gains).

    The recursion runs on the trajectory-last layout (N, ..., B): every small matrix product is
    one broadcast multiply and one sum over contiguous length-B rows, so the cost of a step
    grows with the batch size B at full numpy speed instead of one tiny matmul per trajectory.
    """
    B, N, m = U.shape
    n = p.n
    nz = n + m
    F = np.empty((N, n, nz, B))
    F[:, :, :n] = D.A.transpose(1, 2, 3, 0)
    F[:, :, n:] = D.Bu.transpose(1, 2, 3, 0)
    cz = np.empty((N, nz, B))
    cz[:, :n] = D.cx.transpose(1, 2, 0)
    cz[:, n:] = D.cu.transpose(1, 2, 0)
    czz = np.empty((N, nz, nz, B))
    czz[:, :n, :n] = D.cxx.transpose(1, 2, 3, 0)
    czz[:, n:, n:] = D.cuu.transpose(1, 2, 3, 0)
    czz[:, n:, :n] = D.cux.transpose(1, 2, 3, 0)
    czz[:, :n, n:] = D.cux.transpose(1, 3, 2, 0)
    use_mu = bool(np.any(mu > 0))
    if use_mu:
        # mu f_u' [f_x f_u]: (N, m, nz, B)
        R = mu * (F[:, :, n:, None, :] * F[:, :, None, :, :]).sum(axis=1)
    lo_all = (p.u_low - U).transpose(1, 2, 0)  # (N, m, B)
    hi_all = (p.u_high - U).transpose(1, 2, 0)
    kprev_t = kprev.transpose(1, 0, 2) if m > 1 else None  # (N, B, m)
    k_all = np.empty((N, m, B))
    K_all = np.empty((N, m, n, B))
    Qz_all = np.empty((N, nz, B))  # Q_u, Q_uu of every step are kept for dV
    Qzz_all = np.empty((N, nz, nz, B))
    Vx = np.array(phi_x.T, order="C")  # (n, B), copies: the loop writes into them
    Vxx = np.array(phi_xx.transpose(1, 2, 0), order="C")  # (n, n, B)
    eye_m = np.eye(m)
    # The loop is the solver's Python hot spot (one pass per iteration and step): every product
    # and sum goes into a preallocated buffer (np.add.reduce is what ndarray.sum calls, so the
    # arithmetic and its order are exactly those of the plain broadcast-and-sum formulas)
    add_reduce, multiply = np.add.reduce, np.multiply
    t_FV = np.empty((n, nz, B))
    t_VF = np.empty((n, n, nz, B))
    VF = np.empty((n, nz, B))
    t_FVF = np.empty((n, nz, nz, B))
    t_w = np.empty((nz, m, B))
    w = np.empty((nz, B))
    t_Kw = np.empty((m, n, B))
    Vx_n = np.empty((n, B))
    t_QK = np.empty((nz, m, n, B))
    QG = np.empty((nz, n, B))
    t_KQG = np.empty((m, n, n, B))
    Vxx_n = np.empty((n, n, B))
    Vxx_s = np.empty((n, n, B))
    h = np.empty(B)
    kk = np.empty((m, B))
    free = np.empty(B, dtype=bool)
    gain = np.empty(B)
    compiled = m == 1 and use_numba(cfg.kernel)
    if compiled:
        # the same recursion compiled (esrl.trajopt.kernels): bit-identical, no per-step numpy calls
        c_ = np.ascontiguousarray
        backward_m1()(F, cz, czz, c_(R) if use_mu else np.zeros((1, 1, 1, 1)), use_mu, c_(lo_all), c_(hi_all),
                      Vx, Vxx, k_all, K_all, Qz_all, Qzz_all)
    for k in (() if compiled else range(N - 1, -1, -1)):
        Fk = F[k]
        Qz, Qzz = Qz_all[k], Qzz_all[k]
        multiply(Fk, Vx[:, None], out=t_FV)
        add_reduce(t_FV, axis=0, out=Qz)
        Qz += cz[k]  # Q_z = c_z + F' V_x
        multiply(Vxx[:, :, None], Fk[None], out=t_VF)
        add_reduce(t_VF, axis=1, out=VF)
        multiply(Fk[:, :, None], VF[:, None], out=t_FVF)
        add_reduce(t_FVF, axis=0, out=Qzz)
        Qzz += czz[k]  # Q_zz = c_zz + F' V_xx F
        Qu = Qz[n:]
        Quu = Qzz[n:, n:]
        Qux = Qzz[n:, :n]
        if use_mu:
            Rk = R[k]
            Quu_r = Quu + Rk[:, n:]
            Qux_r = Qux + Rk[:, :n]
        else:
            Quu_r, Qux_r = Quu, Qux
        lo, hi = lo_all[k], hi_all[k]
        if m == 1:
            np.maximum(Quu_r[0, 0], 1e-12, out=h)
            np.divide(-Qu[0], h, out=kk[0])
            np.maximum(kk[0], lo[0], out=kk[0])
            np.minimum(kk[0], hi[0], out=kk[0])
            np.greater(kk[0], lo[0], out=free)
            free &= kk[0] < hi[0]
            np.divide(np.where(free, -1.0, 0.0), h, out=gain)
            K = K_all[k]
            multiply(Qux_r[0], gain, out=K[0])  # (1, n, B)
        else:
            Hq = np.ascontiguousarray(Quu_r.transpose(2, 0, 1))
            Hq = 0.5 * (Hq + np.swapaxes(Hq, 1, 2))
            # more actions than states (magman) or no action cost: Q_uu is singular; a tiny
            # relative ridge keeps the projected Newton steps defined
            dg = np.einsum("bii->bi", Hq)
            ridge = 1e-9 * np.abs(dg).max(axis=1) + 1e-12
            Hq = Hq + ridge[:, None, None] * eye_m
            if m <= 4:
                kq, free_q, Hf = box_qp_active_set(Hq, np.ascontiguousarray(Qu.T), np.ascontiguousarray(lo.T),
                                                   np.ascontiguousarray(hi.T), kprev_t[k])
            else:
                kq, free_q, Hf = box_qp(Hq, np.ascontiguousarray(Qu.T), np.ascontiguousarray(lo.T),
                                        np.ascontiguousarray(hi.T), kprev_t[k], cfg.qp_iterations)
            Kq = -np.linalg.solve(Hf, Qux_r.transpose(2, 0, 1) * free_q[:, :, None])  # (B, m, n)
            K = K_all[k]
            K[...] = Kq.transpose(1, 2, 0)
            kk[...] = kq.T
        k_all[k] = kk
        # V_x = G'(Q_z + Q_zz e), V_xx = G' Q_zz G with G = [I; K], e = [0; k]
        if m == 1:  # the sums over the action axis have one term (same numbers, 4 calls fewer)
            multiply(Qzz[:, n], kk[0], out=w)
            w += Qz
            multiply(K[0], w[n], out=Vx_n)
            Vx_n += w[:n]
            multiply(Qzz[:, n, None], K[0][None], out=QG)
            QG += Qzz[:, :n]
            multiply(K[0][:, None], QG[n][None], out=Vxx_n)
            Vxx_n += QG[:n]
        else:
            multiply(Qzz[:, n:], kk[None], out=t_w)
            add_reduce(t_w, axis=1, out=w)
            w += Qz
            multiply(K, w[n:, None], out=t_Kw)
            add_reduce(t_Kw, axis=0, out=Vx_n)
            Vx_n += w[:n]
            multiply(Qzz[:, n:, None], K[None], out=t_QK)
            add_reduce(t_QK, axis=1, out=QG)
            QG += Qzz[:, :n]
            multiply(K[:, :, None], QG[n:, None], out=t_KQG)
            add_reduce(t_KQG, axis=0, out=Vxx_n)
            Vxx_n += QG[:n]
        np.add(Vxx_n, Vxx_n.transpose(1, 0, 2), out=Vxx_s)
        Vxx_s *= 0.5
        # the next step reads V from these buffers; the buffers of this step are reused
        Vx, Vx_n = Vx_n, Vx
        Vxx, Vxx_s = Vxx_s, Vxx
    Qu_all = Qz_all[:, n:]
    Quu_all = Qzz_all[:, n:, n:]
    dV = np.stack([(k_all * Qu_all).sum(axis=(0, 1)),
                   0.5 * (k_all[:, :, None] * Quu_all * k_all[:, None, :]).sum(axis=(0, 1, 2))], axis=1)
    kB = k_all.transpose(2, 0, 1)  # (B, N, m)
    gn = np.mean(np.max(np.abs(kB) / (np.abs(U) + 1.0), axis=2), axis=1)
    return np.ascontiguousarray(kB), np.ascontiguousarray(K_all.transpose(3, 0, 1, 2)), dV, gn


def _forward(p: Problem, x0, X, U, kff, K, alphas, live=None, kernel: str = "numpy"):
    """Closed-loop rollouts for every alpha: (Xn (B, A, N+1, n), Un (B, A, N, m)).

    Works on transposed (n, B*A) arrays (one contiguous row per state variable). The loop over
    the steps is the solver's Python hot spot (one pass per iteration and step): every step
    writes into preallocated rows (no temporaries, clip as two in-place ufuncs), the same
    arithmetic in the same order as a plain ``ub + (K dx).sum()`` / ``np.clip``."""
    B, N, m = U.shape
    n = p.n
    A = len(alphas)
    BA = B * A
    al = np.tile(np.asarray(alphas, dtype=np.float64), B)  # (B*A,), alpha fastest
    # (N, m, B*A) feed-forward controls and (N, n, B*A) nominal states, (N, m, n, B*A) gains
    ub = np.repeat(U, A, axis=0) + al[:, None, None] * np.repeat(kff, A, axis=0)
    ubt = np.ascontiguousarray(ub.transpose(1, 2, 0))
    Xt = np.ascontiguousarray(np.repeat(X, A, axis=0).transpose(1, 2, 0))
    Kt = np.ascontiguousarray(np.repeat(K, A, axis=0).transpose(1, 2, 3, 0))
    lo = p.u_low[:, None]
    hi = p.u_high[:, None]
    Xn = np.empty((N + 1, n, BA))
    Un = np.empty((N, m, BA))
    Xn[0] = np.repeat(x0, A, axis=0).T
    lv = None if live is None else np.ascontiguousarray(np.repeat(live, A, axis=0).T)  # (N, B*A)
    all_live = None if lv is None else lv.all(axis=1)
    fk = forward_kernel(p) if use_numba(kernel) else None
    if fk is not None:
        # the same rollouts compiled with the fused RK4 step (esrl.trajopt.kernels): bit-identical
        fk(Xt, Kt, ubt, lo[:, 0], hi[:, 0], Xn, Un, _NO_LIVE if lv is None else lv,
           _ALL_LIVE if all_live is None else all_live, lv is not None)
        Xn = Xn.transpose(2, 0, 1).reshape(B, A, N + 1, n)
        Un = Un.transpose(2, 0, 1).reshape(B, A, N, m)
        return Xn, Un
    dx = np.empty((n, BA))
    Kdx = np.empty((m, n, BA))
    add_reduce, subtract, multiply, maximum, minimum = np.add.reduce, np.subtract, np.multiply, np.maximum, np.minimum
    step_into = p.step_t_into
    for k in range(N):
        x, u = Xn[k], Un[k]
        subtract(x, Xt[k], out=dx)
        multiply(Kt[k], dx, out=Kdx)
        add_reduce(Kdx, axis=1, out=u)
        u += ubt[k]
        maximum(u, lo, out=u)
        minimum(u, hi, out=u)
        step_into(x, u, Xn[k + 1])
        if lv is not None and not all_live[k]:
            Xn[k + 1] = np.where(lv[k], Xn[k + 1], x)
    Xn = Xn.transpose(2, 0, 1).reshape(B, A, N + 1, n)
    Un = Un.transpose(2, 0, 1).reshape(B, A, N, m)
    return Xn, Un


_NO_LIVE = np.ones((1, 1), dtype=bool)
_ALL_LIVE = np.ones(1, dtype=bool)


def _rollout(p: Problem, x0: np.ndarray, U: np.ndarray, live: np.ndarray | None) -> np.ndarray:
    if live is None:
        return p.rollout(x0, U)
    rk = p.rollout_kernel()
    if rk is not None:
        return rk.rollout(x0, U, live)
    B, N = U.shape[:2]
    X = np.empty((B, N + 1, p.n))
    X[:, 0] = x0
    for k in range(N):
        X[:, k + 1] = np.where(live[:, k, None], p.step(X[:, k], U[:, k]), X[:, k])
    return X


def solve(problem: Problem, x0: np.ndarray, U0: np.ndarray, cfg: SolverConfig | None = None,
          group: np.ndarray | None = None, prune_factor: float | None = None,
          horizons: np.ndarray | None = None, cost_cap: np.ndarray | None = None) -> SolveResult:
    """Solve problem (5.2) for a batch: x0 (B, n) and initial control guesses U0 (B, N, m).

    ``group`` (B,) ints and ``prune_factor``: trajectories of the same group are different starts
    of the same initial state; once one of them has finished with status ok and cost C, any other
    still running whose true cost exceeds ``prune_factor * C`` after a multiplier update is
    stopped (status ``pruned``). Pruning never touches a finished trajectory.

    ``horizons`` (B,) ints in [1, problem.N]: trajectory b has its own horizon N_b (several
    horizons in one batch, one Python loop over the steps for all of them): its steps k >= N_b
    are frozen (x_{k+1} = x_k, cost 0, no constraints), so X[b, N_b:] repeat x_{N_b}, the
    terminal condition applies to x_{N_b} and the returned cost is that of the N_b steps.
    U[b, N_b:] are the goal action. ``cost_cap`` (B,): a trajectory whose true cost exceeds its
    cap after a multiplier update is stopped (status ``pruned``): the constrained optimum
    would cost even more (e.g. a horizon probe that cannot beat the reference cost).
    """
    cfg = cfg or SolverConfig()
    p = problem
    x0 = np.atleast_2d(np.asarray(x0, dtype=np.float64))
    U = np.clip(np.asarray(U0, dtype=np.float64), p.u_low, p.u_high).copy()
    B, N, m = U.shape
    if N != p.N or x0.shape != (B, p.n):
        raise ValueError(f"x0 {x0.shape} / U0 {U.shape} do not fit the problem (N = {p.N}, n = {p.n})")
    live = None
    if horizons is not None:
        horizons = np.asarray(horizons, dtype=int)
        if horizons.shape != (B,) or horizons.min() < 1 or horizons.max() > N:
            raise ValueError(f"horizons must be (B,) = ({B},) ints in [1, {N}]")
        if horizons.min() < N:
            live = np.arange(N)[None, :] < horizons[:, None]  # (B, N)
            ug = np.clip(np.asarray(p.env.goal_action, dtype=np.float64), p.u_low, p.u_high)
            U[~live] = ug
    dead = None if live is None else ~live
    N_own = np.full(B, N) if live is None else horizons

    def costs(Xs, Us, ids):
        cs = p.stage_costs(Xs, Us)
        return cs if live is None else np.where(live[ids], cs, 0.0)

    everything = np.arange(B)
    with np.errstate(over="ignore", invalid="ignore"):  # a diverging start ends as "nonfinite"
        X = _rollout(p, x0, U, live)
        c = costs(X, U, everything)
        c_mean = np.where(np.isfinite(c).all(axis=1), np.abs(c).mean(axis=1), 1.0)
        if live is not None:
            c_mean = c_mean * N / N_own
        al = _AL(p, B, cfg.rho_init * (1.0 + c_mean), live, cfg.box_margin, cfg.box_margin_ramp, N_own)
        J = al.objective(X, c, everything)
    mu = np.full(B, float(cfg.mu_init))
    kprev = np.zeros((B, N, m))
    K_last = np.zeros((B, N, m, p.n))
    status = np.full(B, "", dtype=object)
    iters = np.zeros(B, dtype=int)
    inner = np.zeros(B, dtype=int)
    outer = np.zeros(B, dtype=int)
    prev_viol = np.full(B, np.inf)
    rho0 = al.rho.copy()
    stall = np.zeros(B, dtype=int)
    bad = ~np.isfinite(J)
    status[bad] = "nonfinite"
    alphas = cfg.alphas
    group = None if group is None else np.asarray(group)

    def violations(idx):
        h = p.terminal_residual(X[idx, -1])
        ge = np.abs(h).max(axis=1)
        bv = np.maximum(0.0, al.box(X[idx], idx)).max(axis=(1, 2)) if p.n_box else np.zeros(len(idx))
        return ge, bv

    while True:
        if group is not None and prune_factor is not None:
            _prune(group, status, X, U, costs, prune_factor, np.nonzero(status == "")[0])
        idx = np.nonzero(status == "")[0]
        if not len(idx):
            break
        Xi, Ui = X[idx], U[idx]
        D = p.derivatives(Xi, Ui)
        if dead is not None:
            dm = dead[idx]
            if dm.any():
                D.A[dm] = np.eye(p.n)
                for arr in (D.Bu, D.c, D.cx, D.cu, D.cxx, D.cuu, D.cux):
                    arr[dm] = 0.0
        phi_x, phi_xx = al.add_derivatives(D, Xi, idx)
        bw = _backward_mm if p.n >= MATMUL_STATES else _backward
        kff, K, dV, gnorm = bw(p, D, Ui, phi_x, phi_xx, mu[idx], kprev[idx], cfg)
        if live is not None:
            gnorm = gnorm * N / N_own[idx]
        kprev[idx] = kff
        K_last[idx] = K
        Bi, A = len(idx), len(alphas)
        # a long trial step can blow a rollout up; its cost is then not finite and it is rejected
        # just below, so the overflow is expected and not worth a warning
        with np.errstate(over="ignore", invalid="ignore"):
            Xn, Un = _forward(p, x0[idx], Xi, Ui, kff, K, alphas, None if live is None else live[idx], cfg.kernel)
            cn = costs(Xn.reshape(Bi * A, N + 1, p.n), Un.reshape(Bi * A, N, m), np.repeat(idx, A))
            Jn = al.objective(Xn.reshape(Bi * A, N + 1, p.n), cn, np.repeat(idx, A)).reshape(Bi, A)
        Jn = np.where(np.isfinite(Jn), Jn, np.inf)
        best = Jn.argmin(axis=1)
        Jbest = Jn[np.arange(Bi), best]
        Jold = J[idx]
        accept = Jbest < Jold
        if log.isEnabledFor(TRACE):
            log.log(TRACE, "ilqr: it %s J %s alpha %s mu %s outer %s rho %s gnorm %s", iters[idx].tolist(),
                    np.round(Jold, 3).tolist(), [alphas[j] if a else 0 for j, a in zip(best, accept)],
                    mu[idx].tolist(), outer[idx].tolist(), al.rho[idx].tolist(), np.round(gnorm, 8).tolist())
        iters[idx] += 1
        inner[idx] += 1
        # accepted steps
        ai = idx[accept]
        if len(ai):
            X[ai] = Xn[accept, best[accept]]
            U[ai] = Un[accept, best[accept]]
            J[ai] = Jbest[accept]
            down = np.where(mu[ai] / cfg.mu_factor < cfg.mu_min, 0.0, mu[ai] / cfg.mu_factor)
            if cfg.mu_small_step > 0:
                # a short accepted step means the quadratic model overshoots: regularise more
                # (Levenberg-Marquardt) instead of less, so the next step is better predicted
                a_acc = np.asarray(alphas)[best[accept]]
                up = np.maximum(cfg.mu_min, mu[ai] * cfg.mu_factor)
                down = np.where(a_acc < cfg.mu_small_step, up, np.where(a_acc >= 0.5, down, mu[ai]))
            mu[ai] = down
        ri = idx[~accept]
        if len(ri):
            mu[ri] = np.maximum(cfg.mu_min, mu[ri] * cfg.mu_factor)
        rel = (Jold - np.where(accept, Jbest, Jold)) / (1.0 + np.abs(Jold))
        small_grad = gnorm < cfg.tol_grad
        converged = (accept & (rel < cfg.tol)) | small_grad | (~accept & (mu[idx] > cfg.mu_max))
        converged |= ~accept & (np.abs(dV).sum(axis=1) <= cfg.tol * (1.0 + np.abs(Jold)))
        if cfg.tol_early > 0:
            ge_i, bv_i = violations(idx)
            unsat = (ge_i > cfg.goal_tol) | (bv_i > cfg.box_tol)
            converged |= unsat & accept & (rel < cfg.tol_early)
        capped = inner[idx] >= cfg.max_inner
        out_of_iters = iters[idx] >= cfg.max_iterations
        # inner loop finished: check the constraints, update the multipliers or stop
        sel = converged | capped | out_of_iters
        fin = idx[sel]
        if not len(fin):
            continue
        conv_f, out_f = converged[sel], out_of_iters[sel]
        ge, bv = violations(fin)
        Xf = X[fin]
        cf = costs(Xf, U[fin], fin)
        finite = np.isfinite(cf).all(axis=1) & np.isfinite(Xf).all(axis=(1, 2))
        sat = (ge <= cfg.goal_tol) & (bv <= cfg.box_tol)
        status[fin[~finite]] = "nonfinite"
        done_ok = finite & sat & conv_f
        status[fin[done_ok]] = "ok"
        rest = finite & ~done_ok
        status[fin[rest & out_f]] = "not_converged"
        upd = rest & ~out_f
        give_up = upd & ((outer[fin] >= cfg.max_outer) | (al.rho[fin] >= cfg.rho_max)) & ~sat
        status[fin[give_up & (ge > cfg.goal_tol)]] = "goal_not_reached"
        status[fin[give_up & (ge <= cfg.goal_tol)]] = "state_violation"
        upd &= ~give_up
        ui = fin[upd]
        if len(ui):
            viol = np.maximum(ge[upd], bv[upd])
            rho = al.rho[ui]
            h = p.terminal_residual(X[ui, -1])
            al.nu[ui] += rho[:, None] * h
            if p.n_box:
                g = al.box(X[ui], ui)
                al.lam[ui] = np.maximum(0.0, al.lam[ui] + rho[:, None, None] * g)
            grow = (viol > 0.25 * prev_viol[ui]) & (viol > 0.1 * min(cfg.goal_tol, cfg.box_tol))
            al.rho[ui] = np.where(grow, np.minimum(rho * cfg.rho_growth, cfg.rho_max), rho)
            if cfg.stall_updates:
                # no progress (violation down by less than 1 %) with the penalty already 1000x
                # its initial value: the constraint cannot be met at this horizon
                sat_u = sat[upd]
                st_ = ~sat_u & (viol >= 0.99 * prev_viol[ui]) & (rho >= 1e3 * rho0[ui])
                stall[ui] = np.where(st_, stall[ui] + 1, 0)
                stop = stall[ui] >= cfg.stall_updates
                if stop.any():
                    status[ui[stop & (ge[upd] > cfg.goal_tol)]] = "goal_not_reached"
                    status[ui[stop & (ge[upd] <= cfg.goal_tol)]] = "state_violation"
            prev_viol[ui] = viol
            outer[ui] += 1
            inner[ui] = 0
            mu[ui] = cfg.mu_init
            cu_ = costs(X[ui], U[ui], ui)
            J[ui] = al.objective(X[ui], cu_, ui)
            if cost_cap is not None:
                over = cu_.sum(axis=1) > np.asarray(cost_cap, dtype=np.float64)[ui]
                status[ui[over]] = "pruned"
    with np.errstate(over="ignore", invalid="ignore"):  # rows with status "nonfinite" included
        cost = costs(X, U, everything).sum(axis=1)
        ge, bv = violations(everything)
    return SolveResult(X=X, U=U, cost=cost, status=status.astype(str), goal_error=ge, box_violation=bv,
                       iterations=iters, outer=outer, K=K_last)


def cost_gradient(problem: Problem, x0: np.ndarray, U: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(J (B,), dJ/dU (B, N, m)) of the total stage cost J = sum_k c_k of the open-loop rollout,
    by the first-order backward (adjoint) pass of the solver's derivatives: lambda_N = 0,
    lambda_k = c_x + f_x' lambda_{k+1}, dJ/du_k = c_u + f_u' lambda_{k+1}."""
    p = problem
    x0 = np.atleast_2d(np.asarray(x0, dtype=np.float64))
    U = np.asarray(U, dtype=np.float64)
    X = p.rollout(x0, U)
    D = p.derivatives(X, U)
    B, N, m = U.shape
    lam = np.zeros((B, p.n))
    g = np.empty((B, N, m))
    for k in range(N - 1, -1, -1):
        g[:, k] = D.cu[:, k] + np.einsum("bij,bi->bj", D.Bu[:, k], lam)
        lam = D.cx[:, k] + np.einsum("bij,bi->bj", D.A[:, k], lam)
    return D.c.sum(axis=1), g


def _prune(group, status, X, U, costs, factor, candidates):
    if not len(candidates):
        return
    okm = status == "ok"
    if not okm.any():
        return
    oki = np.nonzero(okm)[0]
    ok_cost = costs(X[oki], U[oki], oki).sum(axis=1)
    cc = costs(X[candidates], U[candidates], candidates).sum(axis=1)
    for j, b in enumerate(candidates):
        same = group[oki] == group[b]
        if same.any() and status[b] == "":
            if cc[j] > factor * ok_cost[same].min():
                status[b] = "pruned"
