"""Shared HiGHS helpers for the LP/QP fitters (ModeAB, ModeABC, generalised proxy).

Two building blocks:

- :func:`solve_dense_qp`: a small convex QP with a diagonal Hessian and dense inequality rows,
  solved cold by HiGHS' active-set QP solver (ModeAB).
- :class:`RowLP`: an LP ``min c^T y  s.t.  A y = 0,  lo <= y <= hi`` whose *rows* are indexed by
  the features p_j of a linear-in-parameters model. The LP fitters solve the **dual** of their
  thesis LPs: the primal variables beta (one per feature, free) are the multipliers of these
  equality rows, so a primal with N + K constraints and q + 1 free variables becomes a dual with
  only q + 1 rows and the simplex basis has dimension q + 1 instead of N + K. Changing feature j
  changes row j only; :meth:`RowLP.replace_row` swaps that row (delete + append, one call each)
  and keeps the previous basis, so the next :meth:`RowLP.solve` is a warm dual/primal simplex
  restart.

HiGHS row duals: for ``min c^T y s.t. L <= A y <= U`` HiGHS reports row duals lambda with
reduced costs ``d = c - A^T lambda``. The fitters document how beta follows from lambda.
"""
from __future__ import annotations

import logging
import os
from collections import OrderedDict
import sys
import threading
from contextlib import contextmanager
from dataclasses import dataclass

import highspy
import numpy as np

from esrl.registry import ConfigError

log = logging.getLogger(__name__)

INF = highspy.kHighsInf
Status = highspy.HighsModelStatus
#: outcomes that answer the LP (optimal, or no finite optimum); anything else is a solver failure
SETTLED = (Status.kOptimal, Status.kUnbounded, Status.kUnboundedOrInfeasible, Status.kInfeasible)

#: largest |feature value| passed to HiGHS; HiGHS treats |a| >= 1e15 as infinite and large values
#: ruin its scaling, so candidates beyond this are rejected as numerically unusable
MAX_ABS_COEFF = 1e12


_banner = {"done": False}
_banner_lock = threading.Lock()


def _first_highs() -> highspy.Highs:
    """HiGHS prints a copyright banner to fd 1 on its first construction in a process, before any
    option can be set; that first construction runs with fd 1 pointed at /dev/null."""
    with _banner_lock:
        if _banner["done"]:
            return highspy.Highs()
        _banner["done"] = True
        try:
            sys.stdout.flush()
            saved, devnull = os.dup(1), os.open(os.devnull, os.O_WRONLY)
        except (OSError, ValueError, AttributeError):
            return highspy.Highs()
        try:
            os.dup2(devnull, 1)
            return highspy.Highs()
        finally:
            os.dup2(saved, 1)
            os.close(saved)
            os.close(devnull)


def new_highs(time_limit: float | None = None) -> highspy.Highs:
    """A silent HiGHS instance."""
    h = _first_highs()
    h.silent()
    if time_limit is not None and np.isfinite(time_limit):
        h.setOptionValue("time_limit", float(time_limit))
    return h


def hinf(a: np.ndarray) -> np.ndarray:
    """numpy +-inf -> HiGHS' infinity."""
    a = np.asarray(a, dtype=np.float64)
    return np.where(np.isposinf(a), INF, np.where(np.isneginf(a), -INF, a))


def dense_lp(cost, col_lower, col_upper, row_lower, row_upper, A: np.ndarray, offset: float = 0.0,
             rowwise: bool = False) -> highspy.HighsLp:
    """HighsLp with a dense constraint matrix (exact zeros are dropped)."""
    A = np.asarray(A, dtype=np.float64)
    m, n = A.shape
    lp = highspy.HighsLp()
    lp.num_col_, lp.num_row_ = n, m
    lp.col_cost_ = np.asarray(cost, dtype=np.float64)
    lp.col_lower_, lp.col_upper_ = hinf(col_lower), hinf(col_upper)
    lp.row_lower_, lp.row_upper_ = hinf(row_lower), hinf(row_upper)
    lp.offset_ = float(offset)
    M = A if rowwise else A.T  # the major dimension first
    nz = M != 0
    lp.a_matrix_.format_ = highspy.MatrixFormat.kRowwise if rowwise else highspy.MatrixFormat.kColwise
    lp.a_matrix_.start_ = np.concatenate([[0], np.cumsum(nz.sum(axis=1))]).astype(np.int32)
    lp.a_matrix_.index_ = np.nonzero(nz)[1].astype(np.int32)
    lp.a_matrix_.value_ = M[nz]
    return lp


def status_text(status) -> str:
    return str(status).split(".")[-1]


@dataclass
class QPResult:
    status: object
    x: np.ndarray | None
    iterations: int = 0


def solve_dense_qp(hdiag: np.ndarray, cost: np.ndarray, G: np.ndarray, g_upper: np.ndarray,
                   time_limit: float | None = None) -> QPResult:
    """min 1/2 x^T diag(hdiag) x + cost^T x  s.t.  G x <= g_upper, x free (HiGHS QP, cold)."""
    n = len(cost)
    h = new_highs(time_limit)
    model = highspy.HighsModel()
    model.lp_ = dense_lp(cost, np.full(n, -np.inf), np.full(n, np.inf), np.full(len(G), -np.inf), g_upper,
                         G, rowwise=True)
    hes = highspy.HighsHessian()
    hes.dim_ = n
    hes.format_ = highspy.HessianFormat.kTriangular
    nzd = np.nonzero(hdiag)[0]
    start = np.zeros(n + 1, dtype=np.int32)
    start[1:] = np.cumsum(hdiag != 0)
    hes.start_, hes.index_, hes.value_ = start, nzd.astype(np.int32), np.asarray(hdiag, float)[nzd]
    model.hessian_ = hes
    h.passModel(model)
    h.run()
    status = h.getModelStatus()
    if status == Status.kTimeLimit:
        warn_time_limit(time_limit)
    x = np.array(h.getSolution().col_value) if status == Status.kOptimal else None
    return QPResult(status, x, int(h.getInfo().qp_iteration_count))


def solve_ldp(G: np.ndarray, h: np.ndarray, zero_tol: float = 1e-10) -> tuple[str, np.ndarray | None]:
    """Least-distance programming min ||x||_2 s.t. G x >= h by NNLS (Lawson & Hanson, "Solving
    Least Squares Problems", 1974, ch. 23): u = argmin_{u >= 0} ||E u - f|| with E = [G^T; h^T],
    f = e_{n+1}; with r = E u - f, the problem is infeasible iff r = 0, else x = -r_{1..n} / r_{n+1}.

    Returns ("optimal", x), ("infeasible", None) or ("failed", None) (NNLS did not converge).
    """
    from scipy.optimize import nnls

    m, n = G.shape
    if m == 0:
        return "optimal", np.zeros(n)
    E = np.vstack([G.T, h[None, :]])
    f = np.zeros(n + 1)
    f[-1] = 1.0
    try:
        u, _ = nnls(E, f, maxiter=max(50 * m, 1000))
    except Exception as e:  # iteration limit (RuntimeError) or a LAPACK failure
        log.debug("LDP: NNLS failed: %s", e)
        return "failed", None
    r = E @ u - f
    if not np.all(np.isfinite(r)):
        return "failed", None
    if np.linalg.norm(r) <= zero_tol:
        return "infeasible", None
    if r[-1] >= 0:
        return "failed", None
    return "optimal", -r[:-1] / r[-1]


class _Robust(threading.local):
    active = False


_robust = _Robust()


class _TimeLimitHits:
    """Solves stopped by the wall clock: a count (for the fit's info) and whether the current fit
    has already warned about one."""

    def __init__(self):
        self.lock = threading.Lock()
        self.count = 0
        self.warned = False


_time_limit = _TimeLimitHits()


def check_iteration_limit(v) -> None:
    """Config check of a fitter's ``iteration_limit`` (simplex iterations per cold solve)."""
    if v is not None and (isinstance(v, bool) or not isinstance(v, int) or v < 1):
        raise ConfigError(f"iteration_limit = {v!r} is invalid: must be an integer >= 1 (simplex "
                          f"iterations per LP solve) or null (no cap)")


def warn_time_limit(limit: float) -> None:
    """A solve stopped by wall clock, so this fit depends on machine speed: counted, and warned
    once per fit (:func:`start_fit`; a process that never calls it warns once)."""
    with _time_limit.lock:
        _time_limit.count += 1
        if _time_limit.warned:
            return
        _time_limit.warned = True
    log.warning("a HiGHS solve ran into its wall-clock limit (%.3g s) and counts as failed; from here "
                "the fit depends on machine load and is not reproducible bit for bit (raise the "
                "fitter's time_limit: the simplex iteration caps bound the solves)", limit)


def start_fit() -> int:
    """Called at the start of a fit (SNGP): its first time-limited solve warns again (a worker
    process of a sweep runs many fits). Returns the count so far, for :func:`time_limit_hits`."""
    with _time_limit.lock:
        _time_limit.warned = False
        return _time_limit.count


def time_limit_hits(since: int = 0) -> int:
    """Solves stopped by the wall clock in this process since the count ``since``."""
    with _time_limit.lock:
        return _time_limit.count - since


@contextmanager
def robust_solves():
    """Within this block a cold solve that fails numerically is retried on a fresh load of the LP,
    then with the interior-point method, then with the dual and primal simplex and HiGHS'
    clean-up (:attr:`RowLP.FALLBACKS`). Too costly inside an evolution (a failed candidate is just
    rejected there); meant for final refits, whose failure would lose the evolved model."""
    before = _robust.active
    _robust.active = True
    try:
        yield
    finally:
        _robust.active = before


@dataclass
class LPSolution:
    status: object
    y: np.ndarray | None = None  # column values
    row_dual: np.ndarray | None = None  # in *feature* order (row of feature j at index j)
    objective: float = float("nan")
    iterations: int = 0
    warm: bool = False


class RowLP:
    """``min c^T y  s.t.  A y = 0 (one row per feature),  lo <= y <= hi``, kept alive for warm starts.

    Rows are addressed by feature index j; HiGHS' internal order changes as rows are replaced
    (a replaced row is appended at the end), ``_perm[k]`` is the feature held by HiGHS row k.
    """

    def __init__(self, time_limit: float | None = None, iteration_limit: int | None = None):
        self.time_limit = time_limit
        self.iteration_limit = iteration_limit
        self.h: highspy.Highs | None = None
        self._perm: list[int] = []
        self._all_cols: np.ndarray | None = None
        self.has_basis = False

    @property
    def n_rows(self) -> int:
        return len(self._perm)

    def __getstate__(self):
        # a HiGHS instance cannot be pickled: a copy starts empty (the owner rebuilds on its next fit)
        return {"time_limit": self.time_limit, "iteration_limit": self.iteration_limit, "h": None, "_perm": [],
                "_all_cols": None, "has_basis": False}

    #: HiGHS options: Devex pricing in the dual simplex needs ~25% fewer iterations than the
    #: default (dual steepest edge) on warm re-solves after a row change (measured on the
    #: benchmark problem, N = 1000, q = 30, K = 500), for the same optimum
    #: presolve is off: the dual LPs have only q + 1 rows, and presolve made their cold solves
    #: about 5x slower (0.3 s against 0.06 s, N = 961, K = 961, q = 30)
    #: the unscaled solution is not cleaned up (simplex_unscaled_solution_strategy 0): on the
    #: badly scaled duals of nearly dependent SNGP features (matrix entries 1e-9 .. 1) HiGHS
    #: solved the scaled LP in a few hundred iterations, found a 1e-7 .. 5e-6 bound violation
    #: after unscaling, and then spent seconds re-solving the unscaled LP ("possibly dual
    #: unbounded") at ~100 iterations per second. Measured on the 40 slowest LPs of a drone
    #: ModeABC fit (Table 5.7, seed 11): 14 of them hit a 5 s limit with the cleanup and none
    #: without it (81.5 s against 10.9 s in all), with the same optimum where both finish.
    OPTIONS = {"simplex_dual_edge_weight_strategy": 1, "presolve": "off", "simplex_unscaled_solution_strategy": 0}
    #: Warm solves stop after this many simplex iterations and the LP is then solved cold
    #: (typical warm solves: 20-150 iterations, the largest seen 1432). From some bases of nearly
    #: rank-deficient LPs HiGHS loops for thousands of iterations where a cold solve takes 0.05 s.
    #: Every cap that decides a fit's path counts iterations, not seconds, so that the path (and
    #: the model) does not depend on machine load; the wall-clock ``time_limit`` is a safety net.
    WARM_ITERATION_LIMIT = 2500
    #: solvers tried (options, in this order) after a cold solve failed inside
    #: :func:`robust_solves`, each on a fresh load of the LP (HiGHS computes its scaling when a
    #: model is passed, and keeps it while rows are replaced: after many replacements a cold solve
    #: can end "optimal" in the stale scaling with a 1e-5 violation unscaled, i.e. "unknown"):
    #: 1. the same dual simplex, which then solves it (the drone sweep's job 7: 1,219 iterations,
    #:    0.6 s); 2. the interior-point method with crossover; 3. the dual simplex with HiGHS'
    #: clean-up of the unscaled solution; 4. the primal simplex with it. The clean-up can crawl at
    #: a few iterations per second on these LPs (job 7: two 60 s time limits per pruning trial,
    #: 14 min in all, when it came first), so it comes last. The fallbacks have no iteration cap of
    #: the fitter's (they must find the optimum a capped solve missed), but fixed ones of their own
    #: (``FALLBACK_ITERATIONS``), so that which fallback succeeds does not depend on machine load
    FALLBACKS = ({},
                 {"simplex_unscaled_solution_strategy": 1, "solver": "ipm"},
                 {"simplex_unscaled_solution_strategy": 1},
                 {"simplex_unscaled_solution_strategy": 1, "simplex_strategy": 4})
    #: the fallbacks' caps: simplex iterations (also of the crossover), interior-point iterations
    FALLBACK_ITERATIONS = {"simplex_iteration_limit": 50_000, "ipm_iteration_limit": 500}
    DEFAULTS = {"simplex_strategy": 1, "solver": "choose", "ipm_iteration_limit": highspy.kHighsIInf, **OPTIONS}

    def build(self, A: np.ndarray, cost, lo, hi) -> None:
        """(Re)load the whole LP; the next solve is cold."""
        if self.h is None:
            self.h = new_highs(self.time_limit)
            for k, v in self.OPTIONS.items():
                self.h.setOptionValue(k, v)
        m, n = A.shape
        self.h.passModel(dense_lp(cost, lo, hi, np.zeros(m), np.zeros(m), A))
        self._perm = list(range(m))
        self._all_cols = np.arange(n, dtype=np.int32)
        self.has_basis = False

    def replace_row(self, j: int, values: np.ndarray) -> None:
        """Replace the row of feature j by ``values`` (dense, one per column), keeping the basis."""
        h = self.h
        k = self._perm.index(j)
        basis = h.getBasis() if self.has_basis else None
        h.deleteRows(1, np.array([k], dtype=np.int32))
        values = np.asarray(values, dtype=np.float64)
        nz = np.nonzero(values)[0].astype(np.int32)
        h.addRow(0.0, 0.0, len(nz), nz, values[nz])
        self._perm.pop(k)
        self._perm.append(j)
        if basis is not None and basis.valid:
            rs = list(basis.row_status)
            st = rs.pop(k)
            rs.append(st)
            basis.row_status = rs
            if h.setBasis(basis) != highspy.HighsStatus.kOk:
                self.has_basis = False

    def set_costs(self, cols: np.ndarray, values: np.ndarray) -> None:
        """Change the costs of these columns (the basis is kept)."""
        cols = np.asarray(cols, dtype=np.int32)
        self.h.changeColsCost(len(cols), cols, np.asarray(values, dtype=np.float64))

    def basis_snapshot(self):
        """The current basis keyed by feature (rows move as they are replaced), or None."""
        if self.h is None or not self.has_basis:
            return None
        b = self.h.getBasis()
        if not b.valid:
            return None
        rows = dict(zip(self._perm, b.row_status))
        return list(b.col_status), rows

    def restore_basis(self, snap) -> bool:
        """Start the next solve from a :meth:`basis_snapshot` of this LP (same features, possibly
        in other row positions). Returns False (basis kept as it is) when it does not fit."""
        if snap is None or self.h is None:
            return False
        cols, rows = snap
        if len(cols) != len(self._all_cols) or set(rows) != set(self._perm):
            return False
        b = self.h.getBasis()
        b.col_status = cols
        b.row_status = [rows[j] for j in self._perm]
        if self.h.setBasis(b) != highspy.HighsStatus.kOk:
            return False
        self.has_basis = True
        return True

    def _run(self, warm: bool, cap: int | None = None) -> None:
        """One HiGHS run: warm = the warm start's iteration cap, else ``cap`` (None: the
        fitter's cold cap)."""
        # HiGHS' time_limit counts the total run time of the Highs object, not of one run: a
        # model re-solved thousands of times (SNGP) would hit it for good after time_limit
        # seconds in all. Move the limit forward before every run.
        h = self.h
        limit = self.time_limit if self.time_limit is not None and np.isfinite(self.time_limit) else np.inf
        h.setOptionValue("time_limit", float(h.getRunTime() + limit) if np.isfinite(limit) else INF)
        if cap is None:
            cap = highspy.kHighsIInf if self.iteration_limit is None else int(self.iteration_limit)
        h.setOptionValue("simplex_iteration_limit", self.WARM_ITERATION_LIMIT if warm else cap)
        h.run()
        if h.getModelStatus() == Status.kTimeLimit:
            warn_time_limit(limit)

    def _reload(self) -> None:
        """Pass the current LP to HiGHS again: a cold start with freshly computed scaling."""
        self.h.passModel(self.h.getLp())
        self.has_basis = False

    def solve(self) -> LPSolution:
        h = self.h
        warm = self.has_basis
        self._run(warm)
        status = h.getModelStatus()
        if warm and status not in SETTLED:
            # a warm start that stalled (iteration or time cap) or ended in a solver error: solve cold
            log.debug("warm HiGHS solve ended with %s; retrying cold", status_text(status))
            h.clearSolver()
            self._run(False)
            status = h.getModelStatus()
            warm = False
        if _robust.active and status not in SETTLED:
            # a cold dual simplex that ended in numerical trouble (HiGHS: "unknown", a cap): each
            # fallback gets one try, on a fresh load of the LP
            for options in self.FALLBACKS:
                log.debug("cold HiGHS solve ended with %s; retrying with %s", status_text(status), options or "a reload")
                self._reload()
                for option, value in options.items():
                    h.setOptionValue(option, value)
                h.setOptionValue("ipm_iteration_limit", self.FALLBACK_ITERATIONS["ipm_iteration_limit"])
                try:
                    self._run(False, cap=self.FALLBACK_ITERATIONS["simplex_iteration_limit"])
                finally:
                    for option in (*options, "ipm_iteration_limit"):
                        h.setOptionValue(option, self.DEFAULTS[option])
                status = h.getModelStatus()
                if status in SETTLED:
                    break
        info = h.getInfo()
        self.has_basis = status == Status.kOptimal or bool(h.getBasis().valid)
        if status != Status.kOptimal:
            return LPSolution(status, iterations=int(info.simplex_iteration_count), warm=warm)
        sol = h.getSolution()
        lam_k = np.array(sol.row_dual)
        lam = np.empty_like(lam_k)
        lam[self._perm] = lam_k
        return LPSolution(status, np.array(sol.col_value), lam, float(info.objective_function_value),
                          int(info.simplex_iteration_count), warm)


class FeatureCache:
    """Remembers the last feature arrays to find which columns changed since the previous fit.

    The regressor's ``changed`` hint is checked, not trusted: a column counts as changed when any
    of its entries differs (NaN-aware) in any point set.
    """

    def __init__(self):
        self.prev: dict[str, np.ndarray] | None = None

    def changed_columns(self, feats: dict[str, np.ndarray]) -> np.ndarray | None:
        """Indices of changed columns, or None when the shapes differ (nothing comparable)."""
        prev = self.prev
        if prev is None or set(prev) != set(feats) or any(prev[k].shape != feats[k].shape for k in feats):
            return None
        q = next(iter(feats.values())).shape[1]
        diff = np.zeros(q, dtype=bool)
        for k, F in feats.items():
            P = prev[k]
            diff |= np.any((F != P) & ~(np.isnan(F) & np.isnan(P)), axis=0)
        return np.nonzero(diff)[0]

    def __getstate__(self):
        return {"prev": None}

    def store(self, feats: dict[str, np.ndarray]) -> None:
        self.prev = {k: np.array(v, copy=True) for k, v in feats.items()}

    def clear(self) -> None:
        self.prev = None


class WarmModels:
    """One live :class:`RowLP` with its :class:`FeatureCache` per number of features q.

    Fits with different q may interleave (e.g. single-node fits between full-model fits); each q
    keeps its own warm start. Beyond ``keep`` models the least recently used one is dropped.
    Pickling / deep-copying drops the live models (the copy rebuilds on its first fit).
    """

    def __init__(self, time_limit: float | None = None, keep: int = 4, iteration_limit: int | None = None):
        self.time_limit, self.keep, self.iteration_limit = time_limit, keep, iteration_limit
        self._models: OrderedDict[int, tuple[RowLP, FeatureCache]] = OrderedDict()

    def get(self, q: int) -> tuple[RowLP, FeatureCache]:
        if q in self._models:
            self._models.move_to_end(q)
        else:
            self._models[q] = (RowLP(self.time_limit, self.iteration_limit), FeatureCache())
            while len(self._models) > self.keep:
                self._models.popitem(last=False)
        return self._models[q]

    def __getstate__(self):
        return {"time_limit": self.time_limit, "keep": self.keep, "iteration_limit": self.iteration_limit,
                "_models": OrderedDict()}
