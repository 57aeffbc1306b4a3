"""``fitter=mse``: ordinary least squares with a bias term (the Baseline of chapter 4).

Two design forms (Algorithm 6, thesis section 4.2):

- ``target="value"`` (approximate V-iteration): rows M = [1, F_current], targets T = V^D(x)
  (array ``target``): minimise ||M beta - T||^2.
- ``target="bellman"`` (approximate policy iteration, (4.18) without conditions): O = M^c - gamma M^n
  with M^c = [1, F_current], M^n = [1, F_next], targets R = rewards (array ``reward``):
  minimise ||O beta - R||^2. The bias column of O is the constant (1 - gamma): it is kept, so
  beta_0 is identified only through it (for gamma = 1 the bias cancels and the minimum-norm
  solution sets beta_0 = 0).

Fitness = mean squared residual of the fitted form on its own rows, (1/N) ||A beta - y||^2 (for
"bellman" the mean squared Bellman residual).

Optional sparsity (no scikit-learn): ``lasso_alpha > 0`` minimises
(1/2N) ||y - A beta||^2 + lasso_alpha * sum_{j>=1} |beta_j| * std(A_j) by cyclic coordinate descent
on standardised columns (the penalty is on the coefficients of the standardised columns, so it is
scale-free in the features; the bias is not penalised and is eliminated exactly by centering).
``max_features = k > 0`` walks the LASSO path from alpha_max (all coefficients zero) down a
geometric grid of ``lasso_path`` values (to ``lasso_alpha`` if > 0, else alpha_max * 1e-3), keeps
the last model with at most k non-zero feature coefficients and, with ``lasso_refit``, refits that
support by plain least squares (relaxed LASSO). The fitness is always the plain MSE of the returned
coefficients, never the penalised objective.

This module also holds the helpers the other fitters share (feature extraction and checks, the
Bellman design matrix, Condition A weights).
"""
from __future__ import annotations

import logging
from dataclasses import dataclass
from typing import Optional

import numpy as np

from esrl.fitters.base import FitData, Fitter, FitResult
from esrl.registry import ConfigError, register

log = logging.getLogger(__name__)

TARGETS = ("value", "bellman")
#: |r| at or below this is a zero reward (the goal sample, Condition A)
ZERO_REWARD_TOL = 1e-12


# --------------------------------------------------------------------------- shared helpers

def take(features: dict[str, np.ndarray], name: str, n_rows: int, who: str) -> np.ndarray:
    """features[name] as float64 (n_rows, q); a missing name or a wrong shape is a usage error."""
    if name not in features:
        raise ValueError(f"{who}: features[{name!r}] missing; got {sorted(features)}")
    F = np.asarray(features[name], dtype=np.float64)
    if F.ndim == 1:
        F = F[:, None]
    if F.ndim != 2 or F.shape[0] != n_rows:
        raise ValueError(f"{who}: features[{name!r}] has shape {F.shape}; expected ({n_rows}, q)")
    return F


def same_q(arrays: list[np.ndarray], who: str) -> int:
    qs = {a.shape[1] for a in arrays}
    if len(qs) != 1:
        raise ValueError(f"{who}: feature arrays have different numbers of columns {sorted(qs)}")
    return qs.pop()


def bad_values(*arrays: np.ndarray, limit: float | None = None) -> str | None:
    """Why these feature values are unusable (non-finite / too large), or None."""
    for a in arrays:
        if not np.all(np.isfinite(a)):
            return "non-finite feature values (nan/inf)"
        if limit is not None and a.size and np.max(np.abs(a)) > limit:
            return f"feature values beyond +-{limit:g}"
    return None


def failure(who: str, q: int, reason: str, **info) -> FitResult:
    """The result for a candidate that cannot be fitted: fitness inf, zero coefficients."""
    log.debug("%s: candidate rejected: %s", who, reason)
    return FitResult(coef=np.zeros(q + 1), fitness=float("inf"), feasible=False, reason=reason, info=info)


def with_bias(F: np.ndarray) -> np.ndarray:
    return np.concatenate([np.ones((F.shape[0], 1)), F], axis=1)


def bellman_design(Fc: np.ndarray, Fn: np.ndarray, gamma: float) -> np.ndarray:
    """O = M^c - gamma M^n with M = [1, F] ((4.12)); its bias column is (1 - gamma)."""
    return with_bias(Fc) - gamma * with_bias(Fn)


def condition_a_weights(reward: np.ndarray, zero_reward: float | None) -> tuple[np.ndarray, float]:
    """L = diag(1/|r_i|) (Condition A, (4.16)); zero rewards (the goal sample) use ``zero_reward``.

    Default artificial value: the smallest non-zero |r| of the data (so the goal sample weighs as
    much as the most heavily weighted other sample); 1.0 if every reward is zero.
    """
    a = np.abs(np.asarray(reward, dtype=np.float64))
    zero = a <= ZERO_REWARD_TOL
    if zero_reward is None:
        zero_reward = float(a[~zero].min()) if np.any(~zero) else 1.0
    a = np.where(zero, zero_reward, a)
    return 1.0 / a, float(zero_reward)


def lstsq(A: np.ndarray, y: np.ndarray, rcond: float | None) -> tuple[np.ndarray, int]:
    """Minimum-norm least squares (rank deficiency allowed): (beta, rank)."""
    beta, _, rank, _ = np.linalg.lstsq(A, y, rcond=rcond)
    return beta, int(rank)


def bounded_lstsq(A: np.ndarray, y: np.ndarray, rcond: float | None, bound
                  ) -> tuple[np.ndarray, int]:
    """Least squares with |beta_j| <= bound for j >= 1 (the bias beta_0 is free; App. B.2), by
    scipy's bounded-variable least squares when the unbounded solution breaks the bound.
    ``bound``: None (unbounded), a number, or one bound per feature (see :func:`coef_bounds`)."""
    beta, rank = lstsq(A, y, rcond)
    if bound is None or A.shape[1] < 2:
        return beta, rank
    b = np.broadcast_to(np.asarray(bound, dtype=np.float64), (A.shape[1] - 1,))
    if np.all(np.abs(beta[1:]) <= b):
        return beta, rank
    from scipy.optimize import lsq_linear

    lo = np.r_[-np.inf, -b]
    hi = np.r_[np.inf, b]
    res = lsq_linear(A, y, bounds=(lo, hi), method="bvls")
    if not res.success:
        raise np.linalg.LinAlgError(f"bounded least squares failed: {res.message}")
    return np.clip(res.x, lo, hi), rank


def check_coef_bound(v) -> None:
    if v is not None and not v > 0:
        raise ConfigError(f"coef_bound = {v} is invalid: must be > 0 or null (unbounded)")


#: ``coef_norm`` values: how a feature's size enters the coefficient bound (see coef_bounds)
COEF_NORMS = ("max_abs", "range")


def check_coef_norm(norm, bound) -> None:
    if norm is not None and norm not in COEF_NORMS:
        raise ConfigError(f"coef_norm = {norm!r} is invalid; valid: {', '.join(COEF_NORMS)} or null")
    if norm is not None and bound is None:
        raise ConfigError(f"coef_norm = {norm!r} needs a coef_bound: it scales the bound per feature")


def coef_bounds(bound: float | None, norm: str | None, Fc: np.ndarray):
    """The bound on each |beta_j| (j >= 1), for features Fc (N, q) on the training states.

    ``norm = None``: ``bound`` itself (App. B.2, one bound for every weight). Otherwise the bound
    holds for the weights of the normalised features p_j / n_j, i.e. |beta_j| <= bound / n_j,
    with n_j = max_i |p_j(x_i)| (``"max_abs"``) or max_i p_j - min_i p_j (``"range"``; the free
    bias absorbs any offset); a feature with n_j = 0 keeps ``bound``. Beyond the thesis. Why:
    with one bound for all weights a feature's possible share of V is proportional to its own
    magnitude, so a V that spans tens of units forces the search towards large-valued features
    (huge head constants, step functions); measured with fixed polynomial bases, the same
    ModeABC fit gives 95 % success on features scaled to about 100 and 8 % unscaled. The model
    stays exact in the original units: only the bound depends on n_j, never the features."""
    if bound is None or norm is None:
        return bound
    Fc = np.asarray(Fc, dtype=np.float64)
    if Fc.shape[0] == 0:
        return np.full(Fc.shape[1], float(bound))
    n = np.max(np.abs(Fc), axis=0) if norm == "max_abs" else np.ptp(Fc, axis=0)
    with np.errstate(divide="ignore"):
        return np.where(n > 0, bound / np.where(n > 0, n, 1.0), float(bound))


def _soft(z: float, t: float) -> float:
    return np.sign(z) * max(abs(z) - t, 0.0)


def lasso_cd(G: np.ndarray, c: np.ndarray, alpha: float, b0: np.ndarray, max_iter: int, tol: float
             ) -> tuple[np.ndarray, int]:
    """Cyclic coordinate descent for min_b 1/2 b^T G b - c^T b + alpha ||b||_1 (Gram form).

    G = Z^T Z / N and c = Z^T y / N for standardised (centred, unit-variance) columns Z; columns
    with G_jj = 0 keep b_j = 0. Stops when the largest coefficient change of a sweep is below
    tol * max(1, max |b|).
    """
    b = b0.copy()
    p = len(c)
    diag = np.diag(G).copy()
    it = 0
    for it in range(1, max_iter + 1):
        delta = 0.0
        for j in range(p):
            if diag[j] <= 0.0:
                b[j] = 0.0
                continue
            rho = c[j] - G[j] @ b + diag[j] * b[j]
            new = _soft(rho, alpha) / diag[j]
            delta = max(delta, abs(new - b[j]))
            b[j] = new
        if delta <= tol * max(1.0, float(np.max(np.abs(b))) if p else 1.0):
            break
    return b, it


# --------------------------------------------------------------------------- mse

@dataclass
class MSEConfig:
    #: "value": ||[1, F_current] beta - target||^2 (V-iteration); "bellman": ||O beta - reward||^2
    #: with O = M^c - gamma M^n (policy iteration, (4.18) without conditions)
    target: str = "value"
    #: cut-off for small singular values in least squares (None: numpy's default, eps * max(N, q+1))
    rcond: Optional[float] = None
    #: LASSO penalty on standardised coefficients (0 = none)
    lasso_alpha: float = 0.0
    #: at most this many non-zero feature coefficients, chosen on the LASSO path (0 = no limit)
    max_features: int = 0
    #: refit the selected support by plain least squares (max_features only)
    lasso_refit: bool = True
    #: number of alpha values on the LASSO path (max_features only)
    lasso_path: int = 30
    lasso_max_iter: int = 1000
    lasso_tol: float = 1e-7
    #: |beta_j| <= coef_bound for j >= 1 (App. B.2: weights in [-1, 1]); null: unbounded.
    #: Plain least squares only (not with the LASSO options)
    coef_bound: Optional[float] = None
    #: null: the bound as it is (App. B.2); "max_abs" / "range": the bound on the weights of the
    #: features normalised by their max |value| / range on the training states (beyond the
    #: thesis, see :func:`coef_bounds`)
    coef_norm: Optional[str] = None

    def __post_init__(self) -> None:
        check_coef_bound(self.coef_bound)
        check_coef_norm(self.coef_norm, self.coef_bound)
        if self.coef_bound is not None and (self.lasso_alpha > 0 or self.max_features > 0):
            raise ConfigError(f"coef_bound = {self.coef_bound} with lasso_alpha = {self.lasso_alpha} / max_features "
                              f"= {self.max_features} is not supported: the bound applies to plain least squares")
        if self.target not in TARGETS:
            raise ConfigError(f"target = {self.target!r} is invalid; valid: {', '.join(TARGETS)}")
        if self.rcond is not None and not self.rcond >= 0:
            raise ConfigError(f"rcond = {self.rcond} is invalid: must be >= 0 or null")
        if not self.lasso_alpha >= 0:
            raise ConfigError(f"lasso_alpha = {self.lasso_alpha} is invalid: must be >= 0")
        if self.max_features < 0:
            raise ConfigError(f"max_features = {self.max_features} is invalid: must be >= 0 (0 = no limit)")
        if self.lasso_path < 2:
            raise ConfigError(f"lasso_path = {self.lasso_path} is invalid: must be >= 2")
        if self.lasso_max_iter < 1 or not self.lasso_tol > 0:
            raise ConfigError(f"lasso_max_iter = {self.lasso_max_iter}, lasso_tol = {self.lasso_tol} are "
                              f"invalid: need lasso_max_iter >= 1 and lasso_tol > 0")


@register("fitter", "mse", config=MSEConfig)
class MSEFitter(Fitter):
    def __init__(self, config: MSEConfig):
        super().__init__(config)
        if config.target == "value":
            self.needs, self.needs_arrays = ("current",), ("target",)
        else:
            self.needs, self.needs_arrays = ("current", "next"), ("reward",)

    @property
    def who(self) -> str:
        return f"fitter={self.plugin_name}"

    def bind(self, data: FitData) -> None:
        super().bind(data)
        self.N = len(data.point_sets["current"])
        if self.config.target == "value":
            self.y = np.asarray(data.arrays["target"], dtype=np.float64).reshape(-1)
        else:
            self.y = np.asarray(data.arrays["reward"], dtype=np.float64).reshape(-1)
            if len(data.point_sets["next"]) != self.N:
                raise ValueError(f"{self.who}: point sets current ({self.N}) and next "
                                 f"({len(data.point_sets['next'])}) differ in length")
        if len(self.y) != self.N:
            raise ValueError(f"{self.who}: {len(self.y)} targets for {self.N} states")
        self.gamma = float(data.gamma)

    def design(self, features: dict[str, np.ndarray]) -> tuple[np.ndarray | None, str | None, int]:
        """(A, reason, q): the unweighted design matrix with its bias column."""
        Fc = take(features, "current", self.N, self.who)
        if self.config.target == "value":
            q = Fc.shape[1]
            bad = bad_values(Fc)
            return (None if bad else with_bias(Fc)), bad, q
        Fn = take(features, "next", self.N, self.who)
        q = same_q([Fc, Fn], self.who)
        bad = bad_values(Fc, Fn)
        return (None if bad else bellman_design(Fc, Fn, self.gamma)), bad, q

    def fit(self, features: dict[str, np.ndarray], changed: int | None = None) -> FitResult:
        A, bad, q = self.design(features)
        if bad:
            return failure(self.who, q, bad)
        bound = coef_bounds(self.config.coef_bound, self.config.coef_norm,
                            take(features, "current", self.N, self.who))
        return self.solve(A, self.y, q, bound=bound)

    # least squares / LASSO on rows (A, y)
    def solve(self, A: np.ndarray, y: np.ndarray, q: int, info: dict | None = None, bound="config"
              ) -> FitResult:
        """``bound``: the coefficient bound(s) (default: the config's ``coef_bound``)."""
        cfg = self.config
        if isinstance(bound, str):
            bound = cfg.coef_bound
        info = dict(info or {})
        try:
            if cfg.max_features > 0 and cfg.max_features < q:
                beta, extra = self._lasso_path(A, y)
            elif cfg.lasso_alpha > 0:
                beta, extra = self._lasso(A, y, cfg.lasso_alpha)
            else:
                beta, rank = bounded_lstsq(A, y, cfg.rcond, bound)
                extra = {"rank": rank}
        except np.linalg.LinAlgError as e:  # SVD did not converge
            return failure(self.who, q, f"least squares failed: {e}")
        info.update(extra)
        res = A @ beta - y
        mse = float(np.mean(res ** 2)) if len(y) else 0.0
        if not np.isfinite(mse):
            return failure(self.who, q, "non-finite residuals")
        info["mse"] = mse
        return FitResult(coef=beta, fitness=mse, info=info)

    # ----- LASSO
    def _standardise(self, A: np.ndarray, y: np.ndarray):
        """Centre (if the bias column is a non-zero constant) and scale the feature columns."""
        bias = A[:, 0]
        c = float(bias[0]) if len(bias) else 0.0
        center = abs(c) > 1e-12 and np.allclose(bias, c)
        X = A[:, 1:]
        if center:
            xm, ym = X.mean(axis=0), float(y.mean())
        else:
            xm, ym = np.zeros(X.shape[1]), 0.0
        Xc, yc = X - xm, y - ym
        sd = np.sqrt(np.mean(Xc ** 2, axis=0))
        ok = sd > 1e-12 * max(1.0, float(np.max(sd)) if len(sd) else 1.0)
        Z = np.where(ok, Xc / np.where(ok, sd, 1.0), 0.0)
        n = max(len(y), 1)
        return Z.T @ Z / n, Z.T @ yc / n, (center, c, xm, ym, sd, ok)

    @staticmethod
    def _unstandardise(b: np.ndarray, st) -> np.ndarray:
        center, c, xm, ym, sd, ok = st
        coef = np.where(ok, b / np.where(ok, sd, 1.0), 0.0)
        beta0 = (ym - xm @ coef) / c if center else 0.0
        return np.concatenate([[beta0], coef])

    def _lasso(self, A, y, alpha):
        cfg = self.config
        G, cy, st = self._standardise(A, y)
        b, it = lasso_cd(G, cy, alpha, np.zeros(len(cy)), cfg.lasso_max_iter, cfg.lasso_tol)
        beta = self._unstandardise(b, st)
        return beta, {"lasso_alpha": alpha, "lasso_iterations": it, "n_features": int(np.sum(b != 0))}

    def _lasso_path(self, A, y):
        cfg = self.config
        G, cy, st = self._standardise(A, y)
        a_max = float(np.max(np.abs(cy))) if len(cy) else 0.0
        b = np.zeros(len(cy))
        chosen, chosen_alpha = b.copy(), a_max
        if a_max > 0:
            a_min = cfg.lasso_alpha if 0 < cfg.lasso_alpha < a_max else a_max * 1e-3
            for alpha in np.geomspace(a_max, a_min, cfg.lasso_path):
                b, _ = lasso_cd(G, cy, alpha, b, cfg.lasso_max_iter, cfg.lasso_tol)
                if np.sum(b != 0) > cfg.max_features:
                    break
                chosen, chosen_alpha = b.copy(), float(alpha)
        active = np.nonzero(chosen)[0]
        if cfg.lasso_refit:
            cols = np.concatenate([[0], active + 1])
            sub, rank = lstsq(A[:, cols], y, cfg.rcond)
            beta = np.zeros(A.shape[1])
            beta[cols] = sub
        else:
            beta = self._unstandardise(chosen, st)
        return beta, {"lasso_alpha": chosen_alpha, "n_features": int(len(active)),
                      "selected": active.tolist()}
