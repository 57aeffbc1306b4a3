"""``fitter=gproxy``: the generalised proxy-function LP of section 3.2, (3.22)-(3.27).

P(x) = sum_j beta_j p_j(x) (3.15) must rate the optimal next state x_i^o = f(x_i, u_{b_i}) above
every suboptimal one x_ik^s (3.22). With features on the point set ``next_all`` (f(x_i, u_j) for
all actions, (N*M, q), state-major) and the optimal action index b_i (array ``best_action``), each
pair gives a row d = p(x_ik^s) - p(x_i^o) of D (3.24)-(3.25), and (3.27) is

    min_{beta, s}  sum_r -s_r   s.t.  D beta + s <= epsilon,  s <= 0,  beta free,

epsilon < 0 (default -0.001). There is no bias: beta_0 cancels in the differences, and the
returned coefficient vector has beta_0 = 0. Fitness = the optimal infeasibility measure
sum_r -s_r = sum_r max(0, d_r beta - epsilon) (raw sum, 0 = every pair separated by |epsilon|).
The LP is always feasible (beta = 0), so ``feasible`` is True for every finite candidate;
``info["separable"]`` tells whether the measure is 0.

Final refits (SNGP runs them inside :func:`esrl.fitters.lp.robust_solves`): a failed HiGHS solve
of the dual is retried on the primal (3.27) with a fresh solver (:meth:`GProxyFitter.fallback`),
see there for why. During the evolution a failed solve still just rejects the candidate.

Pairs whose two next states coincide exactly (e.g. saturated actions) are dropped: their row is
identically zero for every candidate and would add the constant |epsilon|.

Solved through its dual, which has one row per feature (q rows) instead of one per pair:

    max_y  -epsilon sum_r y_r   s.t.  D^T y = 0,  0 <= y_r <= 1

(HiGHS minimises epsilon sum y). beta = the HiGHS row duals (reduced cost of y_r is
epsilon - d_r beta < 0 exactly for violated pairs, which sit at y_r = 1). Changing feature j
replaces dual row j and re-solves from the previous basis, as for modeabc.
"""
from __future__ import annotations

import logging
from dataclasses import dataclass
from typing import Optional

import numpy as np

from esrl.fitters.base import FitData, Fitter, FitResult
from esrl.fitters import lp as lpmod
from esrl.fitters.lp import MAX_ABS_COEFF, Status, WarmModels, check_iteration_limit, status_text
from esrl.fitters.mse import bad_values, failure, take
from esrl.registry import ConfigError, register

log = logging.getLogger(__name__)


@dataclass
class GProxyConfig:
    #: the strictness margin of (3.26): O beta <= epsilon < 0
    epsilon: float = -0.001
    #: drop pairs whose suboptimal and optimal next states are the same point
    drop_identical: bool = True
    warm_start: bool = True
    #: rebuild (cold solve) when more feature columns than this changed since the previous call
    warm_max_changed: int = 4
    #: seconds per LP solve (a safety net: a solve stopped by it makes the fit depend on load)
    time_limit: float = 60.0
    #: simplex iterations per cold LP solve (deterministic, unlike time_limit); null: no cap
    iteration_limit: Optional[int] = None

    def __post_init__(self) -> None:
        if not self.epsilon < 0:
            raise ConfigError(f"epsilon = {self.epsilon} is invalid: must be < 0 (thesis: -0.001)")
        if self.warm_max_changed < 0:
            raise ConfigError(f"warm_max_changed = {self.warm_max_changed} is invalid: must be >= 0")
        if not self.time_limit > 0:
            raise ConfigError(f"time_limit = {self.time_limit} is invalid: must be > 0 seconds")
        check_iteration_limit(self.iteration_limit)


@register("fitter", "gproxy", config=GProxyConfig)
class GProxyFitter(Fitter):
    needs = ("next_all",)
    needs_arrays = ("best_action",)

    @property
    def who(self) -> str:
        return f"fitter={self.plugin_name}"

    def bind(self, data: FitData) -> None:
        super().bind(data)
        best = np.asarray(data.arrays["best_action"]).reshape(-1).astype(np.int64)
        X = np.asarray(data.point_sets["next_all"], dtype=np.float64)
        N = len(best)
        if N == 0 or len(X) % N:
            raise ValueError(f"{self.who}: next_all has {len(X)} states, not a multiple of N = {N}")
        M = len(X) // N
        if np.any((best < 0) | (best >= M)):
            raise ValueError(f"{self.who}: best_action must lie in [0, {M}), got [{best.min()}, {best.max()}]")
        self.N, self.M = N, M
        i = np.repeat(np.arange(N), M)
        k = np.tile(np.arange(M), N)
        keep = k != best[i]
        sub = i * M + k
        opt = i * M + best[i]
        sub, opt = sub[keep], opt[keep]
        if self.config.drop_identical and len(sub):
            same = np.all(X[sub] == X[opt], axis=1)
            sub, opt = sub[~same], opt[~same]
        self.sub, self.opt = sub, opt
        R = len(sub)
        eps = self.config.epsilon
        self.cost, self.lo, self.hi = np.full(R, eps), np.zeros(R), np.ones(R)
        self.models = WarmModels(self.config.time_limit, iteration_limit=self.config.iteration_limit)
        self.n_cold = self.n_warm = 0

    def fit(self, features: dict[str, np.ndarray], changed: int | None = None) -> FitResult:
        cfg = self.config
        F = take(features, "next_all", self.N * self.M, self.who)
        q = F.shape[1]
        bad = bad_values(F, limit=MAX_ABS_COEFF)
        if bad:
            return failure(self.who, q, bad)
        D = F[self.sub] - F[self.opt]
        R = len(D)
        if q == 0 or R == 0:
            measure = float(R * -cfg.epsilon)
            return FitResult(coef=np.zeros(q + 1), fitness=measure,
                             info={"separable": measure == 0.0, "n_pairs": R, "n_violated": R})
        feats = {"next_all": F}
        # Column scaling as in modeabc: dual row j divided by its largest entry (beta = scaled /
        # scale); each scale depends on its own feature only, so warm row replacement still works.
        scale = np.abs(D).max(axis=0)
        scale = np.where(scale > 0, scale, 1.0)
        Ds = D / scale
        lp, cache = self.models.get(q)
        cols = cache.changed_columns(feats) if cfg.warm_start else None
        # a final refit (robust mode) always starts cold from a fresh load of the rows: it must not
        # depend on the solver state the evolution's last (possibly rejected) candidate left behind
        if cols is None or len(cols) > cfg.warm_max_changed or lpmod._robust.active:
            lp.build(Ds.T, self.cost, self.lo, self.hi)
            self.n_cold += 1
        else:
            for j in cols:
                lp.replace_row(int(j), Ds[:, j])
            self.n_warm += 1
        cache.store(feats)
        sol = lp.solve()
        info = {"iterations": sol.iterations, "warm": sol.warm, "n_pairs": R}
        if sol.status == Status.kOptimal:
            beta = sol.row_dual / scale
            measure = max(0.0, -sol.objective)  # dual optimum = primal optimum sum(-s)
        elif lpmod._robust.active:
            beta, measure, why = self.fallback(Ds)
            info.update({"fallback": why, "status": status_text(sol.status)})
            log.info("%s: the dual LP solve of a final refit ended with HiGHS status %s (q = %d, %d pairs); "
                     "fallback: %s, measure %s", self.who, status_text(sol.status), q, R, why, measure)
            if beta is None:
                return failure(self.who, q, f"LP solve failed: HiGHS status {status_text(sol.status)}; "
                                            f"fallback: {why}", **info)
            beta = beta / scale
        else:
            return failure(self.who, q, f"LP solve failed: HiGHS status {status_text(sol.status)}", **info)
        viol = np.maximum(0.0, D @ beta - cfg.epsilon)
        info.update({"measure_primal": float(viol.sum()), "separable": measure == 0.0,
                     "n_violated": int(np.sum(viol > 1e-9))})
        return FitResult(coef=np.concatenate([[0.0], beta]), fitness=measure, info=info)

    #: a feature column of the scaled D is numerically dependent on the columns before it when its
    #: pivoted-QR diagonal is below this fraction of the largest one
    DEPENDENT_TOL = 1e-9

    def fallback(self, Ds: np.ndarray) -> tuple[np.ndarray | None, float, str]:
        """(3.27) on the column-scaled rows ``Ds`` (R, q) for a final refit whose dual solve failed.

        Why: on Table 3.5 magman (28-29 features, 3528 pairs) SNGP's final refit of the best
        population failed in 2 of 20 runs (seed 3 of the 45 s runs, seed 2 of the 500-generation
        runs) and the evolved model was lost (intercept only, I = 12 %). That refit re-used the LP
        the evolution's last candidate left behind; robust mode now reloads the rows (see ``fit``),
        which alone fixed seed 2 (refit 0.181874, evolved 0.181894). This fallback is the second
        line of defence, for a cold dual simplex that fails on a freshly loaded LP.

        Tried in order, each with a fresh HiGHS (scipy ``linprog``, presolve on): the primal (3.27)
        with all features; then the primal on the features whose columns of Ds are independent by
        pivoted QR (the others keep beta = 0). Both give a measure >= the LP optimum; the first is
        that optimum. Returns (scaled beta or None, measure, description).
        """
        from scipy.linalg import qr
        from scipy.optimize import linprog

        R, q = Ds.shape
        eps = self.config.epsilon

        def primal(cols):
            k = len(cols)
            # variables [beta_cols (k, free), s (R, <= 0)]:  Ds beta + s <= eps,  min -sum s
            A = np.concatenate([Ds[:, cols], np.eye(R)], axis=1)
            res = linprog(np.r_[np.zeros(k), -np.ones(R)], A_ub=A, b_ub=np.full(R, eps),
                          bounds=[(None, None)] * k + [(None, 0.0)] * R, method="highs")
            if res.status != 0 or res.x is None or not np.all(np.isfinite(res.x[:k])):
                return None, res.message
            b = np.zeros(q)
            b[cols] = res.x[:k]
            # the measure of the returned beta, computed from it (not the solver's objective)
            return b, float(np.maximum(0.0, Ds @ b - eps).sum())

        b, m = primal(np.arange(q))
        if b is not None:
            return b, m, "primal"
        first = m
        _, Rq, piv = qr(Ds, mode="economic", pivoting=True)
        d = np.abs(np.diag(Rq))
        keep = np.sort(piv[: int(np.sum(d > self.DEPENDENT_TOL * d[0]))]) if d.size and d[0] > 0 else piv[:0]
        b, m = primal(keep)
        if b is not None:
            return b, m, f"primal on {len(keep)} of {q} independent features"
        return None, float("inf"), f"primal failed ({first}); reduced primal failed ({m})"

    def annotate_coverage(self, model, data: FitData) -> None:
        """Coverage flags of the training samples (same attributes as ``fitter=proxy``).

        Not named ``annotate``, so the pipeline does not call it: section 3.2 derives the policy
        from P alone (deriver=raw), and an annotating fitter's fits are not shared through the
        pipeline's model cache (Table 3.5 pairs raw and fuzzy_baseline jobs per replicate).

        Sample i is covered when P = ``model.value`` rates its optimal next state x_i^o strictly
        above every suboptimal next state x_ik^s (3.22) (suboptimal states identical to x_i^o are
        ignored when ``drop_identical``), i.e. argmax_u P(f(x_i, u)) is the optimal action.
        """
        from esrl.fitters.proxy import attach_coverage

        best = np.asarray(data.arrays["best_action"]).reshape(-1).astype(np.int64)
        X = np.asarray(data.point_sets["next_all"], dtype=np.float64)
        N = len(best)
        M = len(X) // N
        P = np.asarray(model.value(X), dtype=np.float64).reshape(N, M)
        Xr = X.reshape(N, M, -1)
        rows = np.arange(N)
        p_opt = P[rows, best][:, None]
        others = np.ones((N, M), dtype=bool)
        others[rows, best] = False
        if self.config.drop_identical:
            others &= ~np.all(Xr == Xr[rows, best][:, None, :], axis=2)
        ok = np.where(others, P < p_opt, True)
        C = np.all(ok, axis=1) & np.isfinite(p_opt[:, 0])
        attach_coverage(model, C, data.point_sets["current"])
