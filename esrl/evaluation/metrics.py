"""Evaluation metrics of the thesis (sections 2.3, 4.5 and 5.4.2).

Conventions used throughout:
- A trajectory of T steps has states x_0..x_T (T+1 rows), actions u_0..u_{T-1} and rewards
  r_k = rho(x_k, u_k, x_{k+1}), k = 0..T-1. Batched arrays are (K, T+1, n), (K, T, m), (K, T);
  functions on a single trajectory accept the same without the leading K.
- Rewards are negative except at the goal, where they are 0 (ERRATA "Signs and conventions"), so
  returns are <= 0 and ratio metrics divide two non-positive numbers.
- Wrapped dimensions (angles) are compared the short way round (``env.state_difference``).

Metrics
-------
return R_t / p_alg      sum of the rewards of one trajectory (2.3, 4.5: Sigma^i, 5.4.2: R_t).
final_distance (D_alg)  ||scale(x_des) - scale(x_T)||_2 on states mapped onto [0, 1] per
                        dimension with the state box (2.3). The difference is taken first, the short
                        way round for wrapped dims, then divided by (high - low): identical to
                        scaling both states, except that an angle near +pi and one near -pi are
                        close, not a whole range apart.
position_distance (D_t) ||x_des - x_T||_2 over ``env.position_dims`` only, unscaled (5.4.2: "for the
                        pendulum the angle is used; for magman and drone the position"). An env
                        that declares no position dims uses all dims.
success (S_t)           the last 25 *states* of the trajectory, x_{T-24}..x_T, all lie in the 5 %
                        band around the goal: |x_i - x_des,i| <= 0.05 (high_i - low_i) in every
                        dim i of ``env.success_dims`` (4.5, 5.4.2; empty = every dim, the default;
                        the drone checks its position, see esrl.envs.drone). The boundary counts as
                        inside. A trajectory with fewer than 25 states is not successful.
P_alg                   mean_j(p_baseline^j / p_alg^j) * 100 % over runs j paired by initial state
                        (2.3). 100 % for the baseline, > 100 % is better than the baseline.
T_alg                   mean_j(t_alg^j / t_baseline^j) * 100 % (2.3); < 100 % is faster.
O_t                     R_t^o / R_t * 100 % with R_t^o the return of trajectory optimisation from the
                        same initial state (5.4.2); None when no reference returns are known.

Division by zero in the ratios (``safe_ratio``): NaN in either operand gives NaN; 0/0 = 1 (both reached the goal and stayed there:
equal), a/0 = +inf for a != 0 (the denominator is the best possible return, or a zero runtime).
An infinite ratio makes the mean infinite; it is reported as inf (JSON "Infinity") rather than
hidden. Positive returns break the convention; they are used as they are, with a warning.
"""
from __future__ import annotations

import logging
import math
from typing import Any, Sequence

import numpy as np

log = logging.getLogger(__name__)

SUCCESS_WINDOW = 25
SUCCESS_BAND = 0.05


# --- returns -----------------------------------------------------------------------------------
def trajectory_return(rewards: np.ndarray) -> np.ndarray | float:
    """Sum of rewards along the last axis: (T,) -> float, (K, T) -> (K,)."""
    r = np.sum(np.asarray(rewards, dtype=np.float64), axis=-1)
    return float(r) if np.ndim(r) == 0 else r


def mean_return(returns: Sequence[float]) -> float:
    return float(np.mean(np.asarray(returns, dtype=np.float64)))


def median_return(returns: Sequence[float]) -> float:
    return float(np.median(np.asarray(returns, dtype=np.float64)))


# --- distances ---------------------------------------------------------------------------------
def _span(env) -> np.ndarray:
    lo, hi = np.asarray(env.state_low, dtype=np.float64), np.asarray(env.state_high, dtype=np.float64)
    return np.where(hi > lo, hi - lo, 1.0)


def final_distance(env, final_states: np.ndarray) -> np.ndarray | float:
    """D (2.3): Euclidean distance of x_T to the goal on states scaled to [0, 1]; (n,) or (K, n)."""
    d = env.state_difference(np.asarray(final_states, dtype=np.float64), env.goal) / _span(env)
    out = np.linalg.norm(d, axis=-1)
    return float(out) if np.ndim(out) == 0 else out


def position_distance(env, final_states: np.ndarray) -> np.ndarray | float:
    """D_t (5.4.2): unscaled Euclidean distance of x_T to the goal over ``env.position_dims``."""
    dims = list(getattr(env, "position_dims", ()) or range(env.n_states))
    d = env.state_difference(np.asarray(final_states, dtype=np.float64), env.goal)[..., dims]
    out = np.linalg.norm(d, axis=-1)
    return float(out) if np.ndim(out) == 0 else out


# --- success -----------------------------------------------------------------------------------
def within_band(env, states: np.ndarray, band: float = SUCCESS_BAND) -> np.ndarray:
    """(..., n) -> (...) bool: every dim of ``env.success_dims`` (all if empty) within
    ``band`` * (high - low) of the goal."""
    tol = band * (np.asarray(env.state_high, dtype=np.float64) - np.asarray(env.state_low, dtype=np.float64))
    d = np.abs(env.state_difference(np.asarray(states, dtype=np.float64), env.goal))
    dims = list(getattr(env, "success_dims", ()) or range(d.shape[-1]))
    return np.all(d[..., dims] <= tol[dims], axis=-1)


def success(env, states: np.ndarray, window: int = SUCCESS_WINDOW,
            band: float = SUCCESS_BAND) -> np.ndarray | bool:
    """S_t: the last ``window`` states all within the band. (T+1, n) -> bool, (K, T+1, n) -> (K,)."""
    states = np.asarray(states, dtype=np.float64)
    if states.shape[-2] < window:
        out = np.zeros(states.shape[:-2], dtype=bool)
    else:
        out = np.all(within_band(env, states[..., -window:, :], band), axis=-1)
    return bool(out) if np.ndim(out) == 0 else out


def success_rate(successes: Sequence[bool]) -> float:
    """Fraction of successful trajectories in [0, 1] (S_m in percent is 100 times this)."""
    s = np.asarray(successes, dtype=bool)
    return float(np.mean(s)) if s.size else math.nan


# --- ratios ------------------------------------------------------------------------------------
def safe_ratio(num: np.ndarray, den: np.ndarray) -> np.ndarray:
    """num / den elementwise with 0/0 = 1 and a/0 = +inf (see the module docstring)."""
    num = np.asarray(num, dtype=np.float64)
    den = np.asarray(den, dtype=np.float64)
    with np.errstate(divide="ignore", invalid="ignore"):
        r = num / np.where(den == 0, 1.0, den)
    r = np.where(den == 0, np.where(num == 0, 1.0, np.inf), r)
    # an unknown numerator (a failed reference optimisation: R_t^o = NaN) stays unknown, also
    # over a zero return (it must not become an infinite O_t)
    return np.where(np.isnan(num) | np.isnan(den), np.nan, r)


def _paired(a: Sequence[float], b: Sequence[float], what: str) -> tuple[np.ndarray, np.ndarray]:
    a = np.asarray(a, dtype=np.float64).reshape(-1)
    b = np.asarray(b, dtype=np.float64).reshape(-1)
    if a.shape != b.shape:
        raise ValueError(f"{what}: {a.size} and {b.size} runs cannot be paired")
    if a.size == 0:
        raise ValueError(f"{what}: no runs")
    return a, b


def performance_ratio(baseline_returns: Sequence[float], alg_returns: Sequence[float]) -> float:
    """P_alg = mean_j(p_baseline^j / p_alg^j) * 100 %, runs paired by index (initial state)."""
    b, a = _paired(baseline_returns, alg_returns, "P_alg")
    if np.any(b > 0) or np.any(a > 0):
        log.warning("P_alg: positive returns break the convention (rewards <= 0); "
                    "the ratio is computed as is and may be misleading")
    return float(np.mean(safe_ratio(b, a)) * 100.0)


def runtime_ratio(baseline_runtimes: Sequence[float], alg_runtimes: Sequence[float]) -> float:
    """T_alg = mean_j(t_alg^j / t_baseline^j) * 100 %."""
    b, a = _paired(baseline_runtimes, alg_runtimes, "T_alg")
    return float(np.mean(safe_ratio(a, b)) * 100.0)


def optimality(returns: Sequence[float], reference_returns: Sequence[float] | None
               ) -> np.ndarray | None:
    """O_t = R_t^o / R_t * 100 % per trajectory, or None without reference returns."""
    if reference_returns is None:
        return None
    r, ro = _paired(returns, reference_returns, "O_t")
    return safe_ratio(ro, r) * 100.0


# --- summary -----------------------------------------------------------------------------------
def _agg(values: np.ndarray | None, fn) -> float | None:
    if values is None or len(values) == 0:
        return None
    return float(fn(np.asarray(values, dtype=np.float64)))


def _agg_defined(values: np.ndarray | None, fn) -> float | None:
    """fn over the non-NaN values (a failed reference optimisation leaves its O_t NaN: it is left
    out of O_m rather than turning the whole aggregate into NaN); None if none is defined."""
    if values is None:
        return None
    v = np.asarray(values, dtype=np.float64)
    return _agg(v[~np.isnan(v)], fn)


def summarize(env, states: np.ndarray | Sequence[np.ndarray], rewards: np.ndarray | Sequence[np.ndarray],
              *, runtimes: Sequence[float] | None = None,
              reference_returns: Sequence[float] | None = None,
              baseline_returns: Sequence[float] | None = None,
              baseline_runtimes: Sequence[float] | None = None,
              window: int = None, band: float = None) -> dict[str, Any]:
    """Per-trajectory metrics and their aggregates as a JSON-ready dict.

    ``states`` (K, T+1, n) or a list of (T_j+1, n) arrays (lengths may differ), ``rewards``
    (K, T) or a list of (T_j,) arrays, ``runtimes`` (K,) seconds. Baseline returns/runtimes give
    P_alg/T_alg; reference (trajectory-optimisation) returns give O_t."""
    S = [np.asarray(s, dtype=np.float64) for s in states]
    R = [np.asarray(r, dtype=np.float64) for r in rewards]
    if len(S) != len(R):
        raise ValueError(f"{len(S)} state trajectories but {len(R)} reward trajectories")
    K = len(S)
    returns = np.array([trajectory_return(r) for r in R], dtype=np.float64)
    finals = np.array([s[-1] for s in S]).reshape(K, -1) if K else np.zeros((0, env.n_states))
    fdist = np.asarray(final_distance(env, finals), dtype=np.float64).reshape(K)
    pdist = np.asarray(position_distance(env, finals), dtype=np.float64).reshape(K)
    window = SUCCESS_WINDOW if window is None else window
    band = SUCCESS_BAND if band is None else band
    succ = np.array([success(env, s, window=window, band=band) for s in S], dtype=bool)
    opt = optimality(returns, reference_returns)
    rt = None if runtimes is None else np.asarray(runtimes, dtype=np.float64).reshape(K)
    per = {
        "return": returns.tolist(),
        "final_distance": fdist.tolist(),
        "position_distance": pdist.tolist(),
        "success": succ.tolist(),
        "steps": [len(r) for r in R],
        "runtime_s": None if rt is None else rt.tolist(),
        "optimality_percent": None if opt is None else opt.tolist(),
    }
    agg = {
        "n_trajectories": K,
        "mean_return": _agg(returns, np.mean),             # R_alg, \dot R_m
        "median_return": _agg(returns, np.median),         # MRet, \ddot R_m
        "mean_final_distance": _agg(fdist, np.mean),       # D_alg (scaled)
        "mean_position_distance": _agg(pdist, np.mean),    # D_m (position dims)
        "n_success": int(succ.sum()),                      # S_a
        "success_percent": None if K == 0 else 100.0 * success_rate(succ),  # S_m
        "mean_runtime_s": _agg(rt, np.mean),
        "total_runtime_s": _agg(rt, np.sum),
        "mean_optimality_percent": _agg_defined(opt, np.mean),     # O_m, over the defined O_t
        "median_optimality_percent": _agg_defined(opt, np.median),
        "P_alg_percent": None if baseline_returns is None else performance_ratio(baseline_returns, returns),
        "T_alg_percent": (None if baseline_runtimes is None or rt is None
                          else runtime_ratio(baseline_runtimes, rt)),
    }
    return {"aggregate": agg, "per_trajectory": per}


__all__ = ["trajectory_return", "mean_return", "median_return", "final_distance",
           "position_distance", "within_band", "success", "success_rate", "safe_ratio",
           "performance_ratio", "runtime_ratio", "optimality", "summarize",
           "SUCCESS_WINDOW", "SUCCESS_BAND"]
