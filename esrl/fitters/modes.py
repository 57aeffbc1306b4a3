"""The fitting modes of chapter 4 (section 4.4): ``modea``, ``modeab``, ``modeabc``.

All three fit a linear-in-parameters V(x) = [1, p(x)] beta on the policy-iteration ("bellman")
form of Algorithm 6: O = M^c - gamma M^n (4.12) with M = [1, F] on the current states x_i
(point set ``current``) and the next states x*_i = f(x_i, u*_i) (point set ``next``), and
R = rewards r_i (array ``reward``). The bias column of O is (1 - gamma) and is kept.

Condition A ((A), (4.16)): L = diag(1/|r_i|), O_hat = L O, T_hat = L R. Rewards are negative
except at the goal (ERRATA), so T_hat_i = -1 for every non-goal row. The goal sample's zero reward
has no weight 1/|0|: it gets the artificial value ``zero_reward`` (default: the smallest non-zero
|r| of the data, i.e. the goal row weighs like the most heavily weighted other row), and its
T_hat_i is 0.

Condition B ((B), (4.13)-(4.14)): V(x_des) = 0, i.e. T_des beta = 0 with T_des = [1, p(x_des)]
(point set ``goal``), and V(x) - V(x_des) <= omega < 0 on support points, i.e.
([1, F_support] - [1, F_goal]) beta = (F_support - F_goal) beta_{1..q} <= omega (the bias cancels).
Support points: the training states (``support="current"``, chapter 4) or the point set
``support`` (K quasi-random points, chapter 5). Support points equal to x_des are dropped: for
them the row is identically zero and (B) only asks x != x_des. The strict "< omega" of the
thesis is read as "<= omega" (omega itself is the strictness margin).

- ``modea``: min ||L O beta - L R||^2 (weighted least squares).
- ``modeab``: the same objective subject to Condition B: a convex QP (ERRATA: (4.18) keeps the
  squared error). The equality T_des beta = 0 is eliminated exactly (beta_0 = -p(x_des) beta_{1..q});
  if the unconstrained least-squares solution already satisfies the inequalities it is optimal.
  Otherwise the QP is solved in SVD-whitened coordinates y = S V^T beta (unit Hessian: this keeps
  the solve accurate on the ill-conditioned designs SNGP produces; directions outside the range
  of the design get a 1e-8 ridge). There it is a projection onto a polyhedron, i.e. a
  least-distance problem, solved exactly by NNLS (``qp_solver="ldp"``, default, about 1 ms for
  q = 30, K = 500); when NNLS fails or its answer violates condition B by more than 1e-7 the
  HiGHS QP solver decides (``qp_solver="highs"`` uses HiGHS only; ~100x slower).
- ``modeabc``: the LP (4.17) (below).

Fitness of modea/modeab = mean squared weighted residual (1/N) ||L O beta - L R||^2 (the thesis'
1/2 ||.||^2 without the 1/2, divided by N). Infeasible Condition B -> fitness inf, feasible False.

ModeABC, (4.17) with Condition A (ERRATA): variables beta (q+1, free), s-- (N, <= 0),
s- (N, T_hat_i <= s-_i <= 0), s+ (N, >= 0),

    min  -w3 sum s--  - w2 sum s-  + w1 sum s+
    s.t. O_hat beta + s-- + s- + s+ = T_hat,   Condition B,

w1 <= w2 <= w3 (defaults 1, 10, 100: the big weight for errors below rho, ERRATA). For fixed beta
the slacks split the error e_i = T_hat_i - O_hat_i beta optimally, so the LP is
min sum_i phi_i(e_i) with the convex piecewise-linear phi_i(e) = max(w1 e, -w2 e,
-w3 e + (w3 - w2) T_i), T_i = min(T_hat_i, 0) (a positive T_hat, which the reward convention rules
out, would make the s- box empty: its lower bound is clipped at 0). It is solved through its
LP dual, which has only q + 1 rows (one per coefficient) instead of N + K + 1:

    max  sum_i [T_hat_i a_i + (T_hat_i - T_i) c_i]  -  omega sum_k mu_k   (HiGHS minimises the negative)
    s.t. O_hat^T (a + c) - T_des^T z - G^T mu = 0,
         -w2 <= a_i <= w1,  -(w3 - w2) <= c_i <= 0,  z free,  mu_k >= 0,

(a + c = y_i in [-w3, w1] is the multiplier of equality row i; the split makes phi_i's conjugate
linear). beta = minus the HiGHS row duals (reduced costs d = c - A^T lambda). The dual is always
feasible (all zero), so "dual unbounded" is exactly "Condition B infeasible" -> fitness inf.
Changing feature j changes only dual row j: it is replaced in place and the simplex restarts
from the previous basis (the column diff against the previous call decides, ``changed`` is a
hint). Fitness = the optimal objective sum_i phi_i(e_i), recomputed from beta, divided by N when
``normalize`` (default), so it is a mean cost per sample.
"""
from __future__ import annotations

import logging
from dataclasses import dataclass
from typing import Optional

import numpy as np

from esrl.fitters.base import FitData, Fitter, FitResult
from esrl.fitters.lp import (MAX_ABS_COEFF, Status, WarmModels, check_iteration_limit, solve_dense_qp, solve_ldp,
                             status_text)
from esrl.fitters.mse import (bad_values, bellman_design, bounded_lstsq, check_coef_bound, check_coef_norm,
                              coef_bounds, condition_a_weights, failure, lstsq, same_q, take)
from esrl.registry import ConfigError, register

log = logging.getLogger(__name__)

SUPPORTS = ("current", "support")
QP_SOLVERS = ("ldp", "highs")
#: points closer than this (max-norm) to x_des count as the goal state
GOAL_TOL = 1e-12
#: ModeAB: ridge on the directions the objective does not see (rank-deficient designs)
RIDGE = 1e-8


def _check_zero_reward(v) -> None:
    if v is not None and not v > 0:
        raise ConfigError(f"zero_reward = {v} is invalid: must be > 0 or null (the smallest non-zero |r|)")


def _check_omega(v) -> None:
    if not v < 0:
        raise ConfigError(f"omega = {v} is invalid: condition B needs omega < 0 (thesis: -0.001 in chapter 4, "
                          f"-0.1 in chapter 5)")


def _check_support(v) -> None:
    if v not in SUPPORTS:
        raise ConfigError(f"support = {v!r} is invalid; valid: {', '.join(SUPPORTS)}")


def _check_time_limit(v) -> None:
    if not v > 0:
        raise ConfigError(f"time_limit = {v} is invalid: must be > 0 seconds")


@dataclass
class ModeAConfig:
    #: artificial |r| for zero rewards (the goal sample); null: the smallest non-zero |r| in the data
    zero_reward: Optional[float] = None
    #: least-squares singular-value cut-off (None: numpy's default)
    rcond: Optional[float] = None
    #: |beta_j| <= coef_bound for j >= 1 (App. B.2: weights in [-1, 1]); null: unbounded
    coef_bound: Optional[float] = None
    #: null: the bound as it is (App. B.2); "max_abs" / "range": the bound on the weights of the
    #: features normalised by their max |value| / range on the training states (beyond the
    #: thesis, see :func:`esrl.fitters.mse.coef_bounds`)
    coef_norm: Optional[str] = None

    def __post_init__(self) -> None:
        check_coef_bound(self.coef_bound)
        check_coef_norm(self.coef_norm, self.coef_bound)
        _check_zero_reward(self.zero_reward)
        if self.rcond is not None and not self.rcond >= 0:
            raise ConfigError(f"rcond = {self.rcond} is invalid: must be >= 0 or null")


@dataclass
class ModeABConfig(ModeAConfig):
    #: condition B margin: V(x) - V(x_des) <= omega < 0 on the support points
    omega: float = -0.001
    #: condition-B support points: "current" (the training states) or the point set "support"
    support: str = "current"
    #: relative singular-value threshold of the whitening SVD (directions below it are treated as
    #: the null space of the objective; they may still be used by the constraints)
    rank_tol: float = 1e-10
    #: "ldp": NNLS least-distance solve with HiGHS as the fallback; "highs": HiGHS QP only
    qp_solver: str = "ldp"
    #: seconds per QP solve
    time_limit: float = 60.0

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.qp_solver not in QP_SOLVERS:
            raise ConfigError(f"qp_solver = {self.qp_solver!r} is invalid; valid: {', '.join(QP_SOLVERS)}")
        _check_omega(self.omega)
        _check_support(self.support)
        _check_time_limit(self.time_limit)
        if not 0 < self.rank_tol < 1:
            raise ConfigError(f"rank_tol = {self.rank_tol} is invalid: must be in (0, 1)")


@dataclass
class ModeABCConfig:
    #: weight of positive errors e >= 0 (harmless)
    w1: float = 1.0
    #: weight of errors rho < e < 0
    w2: float = 10.0
    #: weight of errors e <= rho (unstable; the big weight, ERRATA)
    w3: float = 100.0
    omega: float = -0.001
    support: str = "current"
    zero_reward: Optional[float] = None
    #: |beta_j| <= coef_bound for the feature coefficients j >= 1, inside the LP (App. B.2: "weights
    #: beta_1..beta_q lie within [-1, 1]", the thesis' guard against over-fitting; the bias is
    #: free); null: unbounded
    coef_bound: Optional[float] = None
    #: null: the bound as it is (App. B.2); "max_abs" / "range": the bound on the weights of the
    #: features normalised by their max |value| / range on the training states, |beta_j| <=
    #: coef_bound / n_j (beyond the thesis, see :func:`esrl.fitters.mse.coef_bounds`). A bound
    #: depends on its own feature only, so a changed feature still changes one dual row
    coef_norm: Optional[str] = None
    #: condition B as hard constraints ("hard", the thesis: an infeasible candidate gets fitness
    #: inf) or as an exact penalty ("penalty": violations t_k of V(x_k) - V(x_des) <= omega cost
    #: w_b t_k; for w_b above the constraint multipliers the optimum is the hard one whenever that
    #: is feasible, and otherwise the fitness still tells an evolving SNGP how far from feasible
    #: a candidate is, instead of a flat inf that gives evolution nothing to climb)
    condition_b: str = "penalty"
    w_b: float = 1.0e4
    #: fitness = LP optimum / N (mean cost per sample) instead of the raw optimum
    normalize: bool = True
    #: re-solve from the previous basis after replacing the rows of changed features
    warm_start: bool = True
    #: rebuild (cold solve) when more feature columns than this changed since the previous call
    warm_max_changed: int = 4
    #: simplex iterations per cold LP solve; a solve that runs out counts as failed (worst
    #: fitness). An iteration cap, unlike a time cap, fails the same candidates on any machine
    #: at any load, so a seed gives the same model. Normal cold solves take 200-1500 iterations
    #: (N = 2524, K = 1000, q = 30); HiGHS was seen looping for tens of thousands on nearly
    #: rank-deficient SNGP feature sets. null: no cap
    iteration_limit: Optional[int] = 10000
    #: seconds per LP solve: a safety net only (a solve stopped by it makes the fit depend on
    #: machine load, and esrl warns); the iteration caps are what normally ends a stalled solve
    time_limit: float = 60.0

    def __post_init__(self) -> None:
        if not (self.w1 >= 0 and self.w2 > 0 and self.w3 > 0):
            raise ConfigError(f"w1 = {self.w1}, w2 = {self.w2}, w3 = {self.w3} are invalid: need w1 >= 0, "
                              f"w2 > 0, w3 > 0")
        if self.w1 > self.w2:
            raise ConfigError(f"w1 = {self.w1} > w2 = {self.w2} is invalid: need w1 <= w2 <= w3 "
                              f"(thesis: w1 << w2 << w3, defaults 1, 10, 100)")
        if self.w2 > self.w3:
            raise ConfigError(f"w2 = {self.w2} > w3 = {self.w3} is invalid: need w1 <= w2 <= w3 "
                              f"(thesis: w1 << w2 << w3, defaults 1, 10, 100)")
        _check_omega(self.omega)
        _check_support(self.support)
        _check_zero_reward(self.zero_reward)
        _check_time_limit(self.time_limit)
        check_iteration_limit(self.iteration_limit)
        if self.condition_b not in ("hard", "penalty"):
            raise ConfigError(f"condition_b = {self.condition_b!r} is invalid; valid: hard, penalty")
        if not self.w_b > 0:
            raise ConfigError(f"w_b = {self.w_b} is invalid: the condition-B penalty weight must be > 0")
        if self.warm_max_changed < 0:
            raise ConfigError(f"warm_max_changed = {self.warm_max_changed} is invalid: must be >= 0")
        check_coef_bound(self.coef_bound)
        check_coef_norm(self.coef_norm, self.coef_bound)


class _BellmanFitter(Fitter):
    """Shared set-up: the Bellman design O, Condition A weights, Condition B support rows."""

    uses_condition_b = False

    def __init__(self, config):
        super().__init__(config)
        needs = ["current", "next"]
        if self.uses_condition_b:
            needs.append("goal")
            if config.support == "support":
                needs.append("support")
        self.needs = tuple(needs)
        self.needs_arrays = ("reward",)

    @property
    def who(self) -> str:
        return f"fitter={self.plugin_name}"

    def bind(self, data: FitData) -> None:
        super().bind(data)
        ps = data.point_sets
        self.N = len(ps["current"])
        if len(ps["next"]) != self.N:
            raise ValueError(f"{self.who}: point sets current ({self.N}) and next ({len(ps['next'])}) differ")
        self.reward = np.asarray(data.arrays["reward"], dtype=np.float64).reshape(-1)
        if len(self.reward) != self.N:
            raise ValueError(f"{self.who}: {len(self.reward)} rewards for {self.N} states")
        self.gamma = float(data.gamma)
        self.L, self.zero_reward = condition_a_weights(self.reward, self.config.zero_reward)
        self.T_hat = self.L * self.reward
        if self.uses_condition_b:
            goal = np.asarray(ps["goal"], dtype=np.float64)
            if goal.shape[0] != 1:
                raise ValueError(f"{self.who}: point set goal must hold one state, got shape {goal.shape}")
            sname = "current" if self.config.support == "current" else "support"
            S = np.asarray(ps[sname], dtype=np.float64)
            self.support_name = sname
            self.support_rows = np.nonzero(np.max(np.abs(S - goal), axis=1) > GOAL_TOL)[0]
            self.n_support_points = len(S)

    def features(self, features: dict[str, np.ndarray]):
        """(Fc, Fn, Fg, Fs, q) with Fs the condition-B rows of the support features."""
        Fc = take(features, "current", self.N, self.who)
        Fn = take(features, "next", self.N, self.who)
        if not self.uses_condition_b:
            return Fc, Fn, None, None, same_q([Fc, Fn], self.who)
        Fg = take(features, "goal", 1, self.who)
        Fs_all = Fc if self.support_name == "current" else take(features, "support", self.n_support_points,
                                                                  self.who)
        q = same_q([Fc, Fn, Fg, Fs_all], self.who)
        return Fc, Fn, Fg, Fs_all[self.support_rows], q


@register("fitter", "modea", config=ModeAConfig)
class ModeAFitter(_BellmanFitter):
    def fit(self, features: dict[str, np.ndarray], changed: int | None = None) -> FitResult:
        Fc, Fn, _, _, q = self.features(features)
        bad = bad_values(Fc, Fn)
        if bad:
            return failure(self.who, q, bad)
        A = self.L[:, None] * bellman_design(Fc, Fn, self.gamma)
        try:
            bound = coef_bounds(self.config.coef_bound, self.config.coef_norm, Fc)
            beta, rank = bounded_lstsq(A, self.T_hat, self.config.rcond, bound)
        except np.linalg.LinAlgError as e:
            return failure(self.who, q, f"least squares failed: {e}")
        mse = float(np.mean((A @ beta - self.T_hat) ** 2))
        if not np.isfinite(mse):
            return failure(self.who, q, "non-finite residuals")
        return FitResult(coef=beta, fitness=mse, info={"mse": mse, "rank": rank, "zero_reward": self.zero_reward})


@register("fitter", "modeab", config=ModeABConfig)
class ModeABFitter(_BellmanFitter):
    uses_condition_b = True

    def fit(self, features: dict[str, np.ndarray], changed: int | None = None) -> FitResult:
        cfg = self.config
        Fc, Fn, Fg, Fs, q = self.features(features)
        bad = bad_values(Fc, Fn, Fg, Fs, limit=MAX_ABS_COEFF)
        if bad:
            return failure(self.who, q, bad)
        A = self.L[:, None] * bellman_design(Fc, Fn, self.gamma)
        t = self.T_hat
        g = Fg[0]
        # eliminate T_des beta = 0: beta_0 = -g . b, beta = [-g . b, b]
        Ae = A[:, 1:] - np.outer(A[:, 0], g)
        Gb = Fs - g  # condition B rows on b: Gb b <= omega
        info = {"zero_reward": self.zero_reward, "n_support": int(len(Gb))}
        if q == 0:
            if len(Gb):
                return failure(self.who, q, "condition B infeasible: no features", **info)
            b = np.zeros(0)
            info["active"] = 0
        else:
            try:
                b, rank = lstsq(Ae, t, cfg.rcond)
            except np.linalg.LinAlgError as e:
                return failure(self.who, q, f"least squares failed: {e}", **info)
            info["rank"] = rank
            # the rows of Gall b <= upper: condition B, then the coefficient bounds (App. B.2)
            Gall, upper = Gb, np.full(len(Gb), cfg.omega)
            if cfg.coef_bound is not None:
                eye = np.eye(q)
                Gall = np.vstack([Gb, eye, -eye])
                bq = np.broadcast_to(coef_bounds(cfg.coef_bound, cfg.coef_norm, Fc), (q,))
                upper = np.r_[upper, bq, bq]
            if len(Gall) and np.any(Gall @ b > upper):
                b = self._qp(Ae, t, Gall, upper, info)
                if b is None:
                    return failure(self.who, q, info.pop("reason"), **info)
            else:
                info["active"] = 0
        beta = np.concatenate([[-g @ b], b])
        mse = float(np.mean((A @ beta - t) ** 2))
        if not np.isfinite(mse):
            return failure(self.who, q, "non-finite residuals", **info)
        info["mse"] = mse
        info["condition_b_violation"] = float(np.max(Gb @ b) - cfg.omega) if len(Gb) else -np.inf
        return FitResult(coef=beta, fitness=mse, info=info)

    def _qp(self, Ae, t, Gb, upper, info):
        """min 1/2 ||Ae b - t||^2 s.t. Gb b <= upper in whitened coordinates; None if it fails."""
        cfg = self.config
        try:
            U, s, Vt = np.linalg.svd(Ae, full_matrices=False)
        except np.linalg.LinAlgError as e:
            info["reason"] = f"SVD failed: {e}"
            return None
        q = Ae.shape[1]
        r = int(np.sum(s > cfg.rank_tol * s[0])) if len(s) and s[0] > 0 else 0
        V = Vt.T
        if V.shape[1] < q:  # N < q: complete the null space
            _, _, Vfull = np.linalg.svd(np.vstack([Ae, np.zeros((q - Ae.shape[0], q))]))
            V = Vfull.T
        # b = V_r S_r^-1 y + V_n z: objective 1/2 ||y - U_r^T t||^2 (+ const), tiny ridge on z
        Tm = np.concatenate([V[:, :r] / s[:r], V[:, r:]], axis=1)
        g = U[:, :r].T @ t
        C = Gb @ Tm
        if cfg.qp_solver == "ldp":
            # x = [y - g, sqrt(RIDGE) z]: min ||x|| s.t. -[C_y, C_z / sqrt(RIDGE)] x >= C_y g - omega
            sr = np.sqrt(RIDGE)
            G = -np.concatenate([C[:, :r], C[:, r:] / sr], axis=1)
            status, x = solve_ldp(G, C[:, :r] @ g - upper)
            info["qp_solver"] = "ldp"
            if status == "infeasible":
                info["reason"] = f"condition B infeasible for these features (omega = {cfg.omega})"
                return None
            if status == "optimal":
                b = Tm @ np.concatenate([g + x[:r], x[r:] / sr])
                viol = float(np.max(Gb @ b - upper))
                if np.isfinite(viol) and viol <= 1e-7 * max(1.0, abs(cfg.omega)):
                    info["active"] = int(np.sum(Gb @ b > upper - 1e-7))
                    return b
            log.debug("%s: LDP %s; falling back to the HiGHS QP", self.who, status)
        cost = np.concatenate([-g, np.zeros(q - r)])
        hdiag = np.concatenate([np.ones(r), np.full(q - r, RIDGE)])
        res = solve_dense_qp(hdiag, cost, C, upper, cfg.time_limit)
        info["qp_solver"] = "highs"
        info["qp_iterations"] = res.iterations
        if res.status == Status.kInfeasible:
            info["reason"] = f"condition B infeasible for these features (omega = {cfg.omega})"
            return None
        if res.status != Status.kOptimal:
            info["reason"] = f"QP solve failed: HiGHS status {status_text(res.status)}"
            return None
        b = Tm @ res.x
        info["active"] = int(np.sum(Gb @ b > upper - 1e-7))
        return b


@register("fitter", "modeabc", config=ModeABCConfig)
class ModeABCFitter(_BellmanFitter):
    uses_condition_b = True

    def bind(self, data: FitData) -> None:
        super().bind(data)
        cfg = self.config
        N, K = self.N, len(self.support_rows)
        self.K = K
        self.T_low = np.minimum(self.T_hat, 0.0)  # the s- lower bound (clipped, see module doc)
        # dual columns: a (N) | c (N) | z (1) | mu (K)
        self.cost = np.concatenate([-self.T_hat, -(self.T_hat - self.T_low), [0.0], np.full(K, cfg.omega)])
        self.col_lo = np.concatenate([np.full(N, -cfg.w2), np.full(N, -(cfg.w3 - cfg.w2)), [-np.inf], np.zeros(K)])
        # exact penalty on condition B = an upper bound w_b on its multipliers mu_k in the dual
        mu_hi = cfg.w_b if cfg.condition_b == "penalty" else np.inf
        self.col_hi = np.concatenate([np.full(N, cfg.w1), np.zeros(N), [np.inf], np.full(K, mu_hi)])
        self.bounded = cfg.coef_bound is not None
        self.models = WarmModels(cfg.time_limit, iteration_limit=cfg.iteration_limit)
        self.n_cold = self.n_warm = 0
        # reject(): the LP state of the fit before the last one, to warm-start the next candidate
        # from the accepted model's optimal basis (not from the rejected candidate's)
        self._undo = None
        # q -> (feature columns whose LP rows hold a rejected candidate's values, the basis of the
        # accepted fit before it)
        self._stale: dict[int, tuple[set[int], object]] = {}
        self._changed: set[int] = set()

    def _row(self, Oh_j: np.ndarray, td_j: float, G_j: np.ndarray | None, j: int, q: int) -> np.ndarray:
        """Dual row of feature j (1-based; 0 is the bias) of a q-feature model."""
        G_part = np.zeros(self.K) if G_j is None else -G_j
        row = np.concatenate([Oh_j, Oh_j, [-td_j], G_part, np.zeros(2 * q if self.bounded else 0)])
        if self.bounded and j >= 1:
            row[self._bound_col(j, q)] = 1.0
            row[self._bound_col(j, q) + q] = -1.0
        return row

    def _bound_col(self, j: int, q: int) -> int:
        """Column of s+_j (s-_j is q further): the multipliers of beta_j <= b and -beta_j <= b."""
        return 2 * self.N + 1 + self.K + (j - 1)

    def _matrix(self, Oh, Fg, Gb) -> np.ndarray:
        q = Oh.shape[1] - 1
        nb = 2 * q if self.bounded else 0
        A = np.zeros((q + 1, 2 * self.N + 1 + self.K + nb))
        A[:, :self.N] = Oh.T
        A[:, self.N:2 * self.N] = Oh.T
        A[:, 2 * self.N] = -np.concatenate([[1.0], Fg[0]])
        A[1:, 2 * self.N + 1:2 * self.N + 1 + self.K] = -Gb.T
        if nb:
            off = 2 * self.N + 1 + self.K
            A[1:, off:off + q] = np.eye(q)
            A[1:, off + q:off + 2 * q] = -np.eye(q)
        return A

    def _costs(self, q: int, scale: np.ndarray, bound):
        """Column costs and bounds of a q-feature dual. The bound columns cost bound_j * scale_j:
        the LP works on scaled coefficients beta_j * scale_j, whose bound is bound_j * scale_j."""
        if not self.bounded:
            return self.cost, self.col_lo, self.col_hi
        b = bound * scale[1:]
        return (np.concatenate([self.cost, b, b]), np.concatenate([self.col_lo, np.zeros(2 * q)]),
                np.concatenate([self.col_hi, np.full(2 * q, np.inf)]))

    def fit(self, features: dict[str, np.ndarray], changed: int | None = None) -> FitResult:
        cfg = self.config
        self._undo = None
        Fc, Fn, Fg, Fs, q = self.features(features)
        bad = bad_values(Fc, Fn, Fg, Fs, limit=MAX_ABS_COEFF)
        if bad:
            return failure(self.who, q, bad)  # the LP keeps the previously loaded features
        Oh = self.L[:, None] * bellman_design(Fc, Fn, self.gamma)
        Gb = Fs - Fg[0]
        feats = {"current": Fc, "next": Fn, "goal": Fg, "support": Fs}
        # Column scaling: each coefficient's dual row is divided by its largest entry, so features
        # of very different magnitudes (SNGP allows outputs up to 1e8) keep the LP well
        # conditioned; beta = beta_scaled / scale. A column's scale depends only on its own
        # feature, so a changed feature still changes one dual row (warm start intact).
        Tg = np.concatenate([[1.0], Fg[0]])
        scale = np.maximum.reduce([np.abs(Oh).max(axis=0), np.abs(Tg),
                                   np.concatenate([[0.0], np.abs(Gb).max(axis=0) if self.K else np.zeros(q)])])
        scale = np.where(scale > 0, scale, 1.0)
        scale[0] = 1.0  # the bias row is left as it is (its goal entry is the constant 1)
        Oh_s, Fg_s, Gb_s = Oh / scale, Fg / scale[1:], Gb / scale[1:]
        bound = (np.broadcast_to(coef_bounds(cfg.coef_bound, cfg.coef_norm, Fc), (q,))
                 if self.bounded else None)
        lp, cache = self.models.get(q)
        cols = cache.changed_columns(feats) if cfg.warm_start else None
        stale, accepted_basis = self._stale.pop(q, (set(), None))
        undo = (q, cache.prev, accepted_basis if stale else lp.basis_snapshot())
        if cols is None or len(cols) > cfg.warm_max_changed:
            lp.build(self._matrix(Oh_s, Fg_s, Gb_s), *self._costs(q, scale, bound))
            self.n_cold += 1
        else:
            rows = sorted(set(int(c) for c in cols) | stale)
            for j in rows:
                lp.replace_row(j + 1, self._row(Oh_s[:, j + 1], Fg_s[0, j], Gb_s[:, j], j + 1, q))
            if self.bounded and rows:  # a feature's scale moves the cost of its bound columns
                bc = np.array([self._bound_col(j + 1, q) for j in rows])
                bv = bound[np.array(rows)] * scale[np.array(rows) + 1]
                lp.set_costs(np.concatenate([bc, bc + q]), np.concatenate([bv, bv]))
            if stale:  # the rows are the accepted model's again (plus this candidate's changes)
                lp.restore_basis(accepted_basis)
            self.n_warm += 1
        cache.store(feats)
        self._undo = undo
        self._changed = set(range(q)) if cols is None else set(int(c) for c in cols)
        sol = lp.solve()
        info = {"zero_reward": self.zero_reward, "n_support": self.K, "iterations": sol.iterations,
                "warm": sol.warm}
        if sol.status in (Status.kUnbounded, Status.kUnboundedOrInfeasible):
            return failure(self.who, q, f"condition B infeasible for these features (omega = {cfg.omega}; "
                           f"the LP dual is unbounded)", **info)
        if sol.status != Status.kOptimal:
            return failure(self.who, q, f"LP solve failed: HiGHS status {status_text(sol.status)}", **info)
        beta = -sol.row_dual / scale
        e = self.T_hat - Oh @ beta
        cost = self.phi(e)
        obj = float(np.sum(cost))
        if not np.isfinite(obj):
            return failure(self.who, q, "non-finite LP solution", **info)
        violation = np.maximum(Gb @ beta[1:] - cfg.omega, 0.0) if self.K else np.zeros(0)
        penalty = cfg.w_b * float(np.sum(violation)) if cfg.condition_b == "penalty" else 0.0
        feasible = not (violation.size and violation.max() > 1e-7 * max(1.0, abs(cfg.omega)))
        region = np.where(e >= -1e-9, 0, np.where(e >= self.T_low - 1e-9, 1, 2)).astype(np.int8)
        info.update({
            "objective": obj, "lp_objective": -sol.objective,
            "region": region, "n_region": np.bincount(region, minlength=3).tolist(),
            "condition_b_violation": float(np.max(Gb @ beta[1:]) - cfg.omega) if self.K else -np.inf,
            "goal_value": float(np.concatenate([[1.0], Fg[0]]) @ beta),
        })
        info["condition_b_penalty"] = penalty
        total = obj + penalty
        fitness = total / self.N if (cfg.normalize and self.N) else total
        return FitResult(coef=beta, fitness=fitness, feasible=feasible,
                         reason="" if feasible else "condition B violated (penalised)", info=info)

    def reject(self) -> None:
        """Back to the previous fit's features: the next fit's changes are measured against them
        and it starts from that fit's optimal basis once the rejected rows are put back."""
        if self._undo is None:
            return
        q, prev, basis = self._undo
        self._undo = None
        _, cache = self.models.get(q)
        if prev is None:
            cache.clear()
            return
        cache.prev = prev
        # the LP rows of the last fit's changed columns hold the rejected values
        self._stale[q] = (self._changed, basis)

    def phi(self, e: np.ndarray) -> np.ndarray:
        """Per-row cost of error e_i = T_hat_i - O_hat_i beta at the optimal slack split."""
        cfg = self.config
        return np.maximum(np.maximum(cfg.w1 * e, -cfg.w2 * e), -cfg.w3 * e + (cfg.w3 - cfg.w2) * self.T_low)
