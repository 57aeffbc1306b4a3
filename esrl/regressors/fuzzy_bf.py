"""Fuzzy basis-function regressor, thesis section 4.2.1: triangular BFs as linear features.

The features of the linear-in-parameters model (4.7), ``V(x) = beta_0 + sum_j beta_j p_j(x)``,
are the normalised triangular basis functions ``phi_j`` of an equidistant grid over the state
box (:class:`esrl.models.fuzzy.TriangularBasis`, the Cartesian product of per-dimension hats).
Any fitter (mse, modea, modeab, modeabc, ...) therefore works with this regressor exactly as
with SNGP: the regressor evaluates the basis on every point set the fitter ``needs`` as dense
``(N_s, q)`` arrays, calls ``fitter.bind(data)`` and ``fitter.fit(features)`` once, and returns
the single model.

Data (``FitData.arrays``) this regressor reads, besides the fitter's point sets:

- ``state_low`` (n,), ``state_high`` (n,): the state box the grid spans (both ends included);
- ``wrap_mask`` (n,) bool: periodic dimensions (e.g. angles), required when ``wrap`` is true
  (the default); with ``wrap: false`` it is ignored and every dimension is a plain interval.
  A wrapped dimension ties its two end nodes (see :mod:`esrl.models.fuzzy`), so it has
  ``counts[i] - 1`` basis functions;
- ``actions`` (M, m), optional: stored on the model as the action set it was learned on.

Redundancy with the bias
    The basis functions sum to one everywhere, so ``{1, phi_1..phi_N}`` is rank deficient.
    With ``redundancy: drop_last`` (default) the last basis function (highest index in C order:
    the corner at ``high`` of every non-wrapped dimension) is omitted from the features; the
    span is unchanged (``phi_N = 1 - sum_{j<N} phi_j``), there are ``q = N - 1`` features and
    the node value of the dropped function is ``beta_0``. With ``redundancy: keep`` all N
    functions are features and the fitter must cope with the rank deficiency (e.g. a minimum
    norm least-squares solve).

The model, :class:`FuzzyBFV`, is the multilinear interpolant with node values
``theta_j = beta_0 + beta_{k(j)}`` (``theta = beta_0`` at a dropped node), i.e. a
:class:`~esrl.models.fuzzy.FuzzyV` that also keeps the fitted ``coef`` and ``feature_index``;
it is saved as data (npz, or JSON if the file name ends in ``.json``).
"""
from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from esrl.models.fuzzy import FuzzyV, TriangularBasis, check_grid_counts
from esrl.regressors.base import RegressionResult, Regressor
from esrl.registry import ConfigError, register

REDUNDANCY = ("drop_last", "keep")
_FORMAT = "esrl.fuzzy_bf_v/1"


@dataclass
class FuzzyBFConfig:
    """Defaults: a 21 x 21 grid (Table 4.1 sweeps 61 x 61, 59 x 59, ..., 11 x 11)."""

    #: grid points per state dimension (one entry per state dimension, each >= 2)
    counts: list[int] = field(default_factory=lambda: [21, 21])
    #: use the data's ``wrap_mask`` (periodic dims); false treats every dim as an interval
    wrap: bool = True
    #: how the sum-to-one redundancy with the bias is removed: "drop_last" or "keep"
    redundancy: str = "drop_last"
    #: refuse to build dense feature arrays larger than this (bytes, all point sets together)
    max_feature_bytes: int = 4 * 1024**3

    def __post_init__(self) -> None:
        self.counts = check_grid_counts(self.counts)
        if self.redundancy not in REDUNDANCY:
            raise ConfigError(f"redundancy = {self.redundancy!r} is invalid; valid: {', '.join(REDUNDANCY)}")
        if self.max_feature_bytes < 1:
            raise ConfigError(f"max_feature_bytes = {self.max_feature_bytes} is invalid: must be >= 1")


def dense_features(basis: TriangularBasis, X: np.ndarray, feature_index: np.ndarray) -> np.ndarray:
    """phi_j(X) for j in ``feature_index``: a dense (B, len(feature_index)) array."""
    X = np.asarray(X, dtype=np.float64)
    cols, wts = basis.corners(X)  # (B, 2^n) each
    col_of = np.full(basis.size, -1, dtype=np.int64)
    col_of[feature_index] = np.arange(feature_index.size)
    c = col_of[cols]
    keep = c >= 0
    rows = np.broadcast_to(np.arange(X.shape[0])[:, None], cols.shape)
    F = np.zeros((X.shape[0], feature_index.size), dtype=np.float64)
    np.add.at(F, (rows[keep], c[keep]), wts[keep])  # add: duplicate corners (counts == 2, wrapped)
    return F


class FuzzyBFV(FuzzyV):
    """V(x) = coef[0] + sum_j coef[j+1] phi_{feature_index[j]}(x) on a :class:`TriangularBasis`.

    Evaluated as the multilinear interpolant of the node values
    ``theta = coef[0] + scatter(coef[1:], feature_index)`` (exact because the basis sums to 1).
    Capabilities ``{"value", "grad"}``.
    """

    default_filename = "fuzzy_bf_v.npz"

    def __init__(self, basis: TriangularBasis, coef, feature_index=None, actions=None,
                 gamma: float | None = None, info: dict | None = None):
        coef = np.asarray(coef, dtype=np.float64).reshape(-1)
        if feature_index is None:
            feature_index = np.arange(basis.size - 1) if coef.size == basis.size else np.arange(basis.size)
        fi = np.asarray(feature_index)
        if fi.ndim != 1 or (fi.size and not np.issubdtype(fi.dtype, np.integer)):
            raise ValueError(f"feature_index must be a 1-D integer array, got {fi.dtype} {fi.shape}")
        fi = fi.astype(np.int64)
        if fi.size and (fi.min() < 0 or fi.max() >= basis.size or np.unique(fi).size != fi.size):
            raise ValueError(f"feature_index must be distinct basis indices in [0, {basis.size})")
        if coef.size != fi.size + 1:
            raise ValueError(f"coef has {coef.size} entries; expected len(feature_index) + 1 = {fi.size + 1}")
        if not np.all(np.isfinite(coef)):
            raise ValueError("coef must be finite")
        theta = np.full(basis.size, coef[0])
        theta[fi] += coef[1:]
        super().__init__(basis, theta, actions=actions, gamma=gamma, info=info)
        self.coef = coef
        self.feature_index = fi

    @property
    def n_features(self) -> int:
        return int(self.feature_index.size)

    def features(self, x: np.ndarray) -> np.ndarray:
        """The feature matrix (B, q) the coefficients were fitted on."""
        X, _ = self._states(x)
        return dense_features(self.basis, X, self.feature_index)

    # --- persistence: numbers only -----------------------------------------------------------------
    def to_dict(self) -> dict[str, Any]:
        return {"format": _FORMAT, "basis": self.basis.to_dict(), "coef": self.coef.tolist(),
                "feature_index": self.feature_index.tolist(),
                "actions": None if self.actions is None else self.actions.tolist(),
                "gamma": self.gamma}

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> "FuzzyBFV":
        if not isinstance(d, dict) or d.get("format") != _FORMAT:
            fmt = d.get("format") if isinstance(d, dict) else None
            raise ValueError(f"not a fuzzy BF V model (format {fmt!r}, expected {_FORMAT!r})")
        b = d["basis"]
        basis = TriangularBasis(_numbers(b["low"], "basis.low"), _numbers(b["high"], "basis.high"),
                                _numbers(b["counts"], "basis.counts"),
                                np.asarray(b["wrap_mask"], dtype=bool))
        fi = np.asarray(d["feature_index"])
        if fi.size and not np.issubdtype(fi.dtype, np.integer):
            raise ValueError("feature_index: expected integers")
        actions = d.get("actions")
        gamma = d.get("gamma")
        return cls(basis, _numbers(d["coef"], "coef"), fi.astype(np.int64),
                   None if actions is None else _numbers(actions, "actions"),
                   None if gamma is None else float(_numbers([gamma], "gamma")[0]))

    def save(self, path: str | Path) -> Path:
        """Write to ``path``: JSON if it ends with ``.json``, else a numpy ``.npz`` (no pickle)."""
        path = Path(path)
        if path.suffix == ".json":
            path.write_text(json.dumps(self.to_dict(), allow_nan=False))
            return path
        arrays = {"format": np.array(_FORMAT), "low": self.basis.low, "high": self.basis.high,
                  "counts": self.basis.counts, "wrap_mask": self.basis.wrap_mask,
                  "coef": self.coef, "feature_index": self.feature_index,
                  "gamma": np.array(np.nan if self.gamma is None else self.gamma)}
        if self.actions is not None:
            arrays["actions"] = self.actions
        with open(path, "wb") as fh:
            np.savez(fh, **arrays)
        return path

    @classmethod
    def load(cls, path: str | Path) -> "FuzzyBFV":
        path = Path(path)
        if path.suffix == ".json":
            return cls.from_dict(json.loads(path.read_text()))
        with np.load(path, allow_pickle=False) as z:
            if "format" not in z.files or str(z["format"]) != _FORMAT:
                raise ValueError(f"{path}: not a fuzzy BF V model (expected format {_FORMAT!r})")
            basis = TriangularBasis(z["low"], z["high"], z["counts"], z["wrap_mask"])
            gamma = float(z["gamma"])
            actions = z["actions"] if "actions" in z.files else None
            return cls(basis, z["coef"], z["feature_index"], actions, None if np.isnan(gamma) else gamma)

    def __repr__(self) -> str:
        return f"FuzzyBFV(N={self.basis.size}, q={self.n_features}, n={self.basis.n})"


def _numbers(v: Any, where: str) -> np.ndarray:
    a = np.asarray(v)
    if a.dtype == object or not (np.issubdtype(a.dtype, np.number)) or np.issubdtype(a.dtype, np.complexfloating):
        raise ValueError(f"{where}: expected numbers")
    a = a.astype(np.float64)
    if not np.all(np.isfinite(a)):
        raise ValueError(f"{where}: expected finite numbers")
    return a


@register("regressor", "fuzzy_bf", config=FuzzyBFConfig)
class FuzzyBFRegressor(Regressor):
    """Triangular basis functions on an equidistant grid as the features (thesis 4.2.1)."""

    model_capabilities = FuzzyBFV.capabilities

    def __init__(self, config: FuzzyBFConfig):
        self.config = config

    def basis_for(self, data) -> TriangularBasis:
        cfg = self.config
        arrays = data.arrays
        for name in ("state_low", "state_high"):
            if name not in arrays:
                raise ValueError(f"regressor=fuzzy_bf needs the array {name!r} (the state box) in the "
                                 f"fit data; it has {', '.join(sorted(arrays)) or 'no arrays'}")
        low = np.asarray(arrays["state_low"], dtype=np.float64).reshape(-1)
        high = np.asarray(arrays["state_high"], dtype=np.float64).reshape(-1)
        if len(cfg.counts) != low.size:
            raise ValueError(f"regressor=fuzzy_bf: counts = {cfg.counts} has {len(cfg.counts)} entries; "
                             f"the state has {low.size} dimensions")
        if cfg.wrap:
            if "wrap_mask" not in arrays:
                raise ValueError("regressor=fuzzy_bf with wrap=true needs the array 'wrap_mask' in the "
                                 "fit data (set wrap=false to treat every dimension as an interval)")
            wrap = np.asarray(arrays["wrap_mask"], dtype=bool).reshape(-1)
        else:
            wrap = np.zeros(low.size, dtype=bool)
        return TriangularBasis(low, high, cfg.counts, wrap)

    def feature_index(self, basis: TriangularBasis) -> np.ndarray:
        if self.config.redundancy == "drop_last":
            return np.arange(basis.size - 1, dtype=np.int64)
        return np.arange(basis.size, dtype=np.int64)

    def fit(self, data, fitter, seed: int = 0, warm_start: Any = None) -> RegressionResult:
        """One fit: evaluate the basis on the point sets the fitter needs, fit once.
        ``seed`` and ``warm_start`` are unused (the regressor is deterministic)."""
        basis = self.basis_for(data)
        fi = self.feature_index(basis)
        names = [s for s in fitter.needs if s in data.point_sets]
        total = sum(int(np.asarray(data.point_sets[s]).shape[0]) for s in names) * fi.size * 8
        if total > self.config.max_feature_bytes:
            raise ValueError(f"regressor=fuzzy_bf: dense features for {', '.join(names)} would take "
                             f"{total / 1024**3:.2f} GiB (> max_feature_bytes = "
                             f"{self.config.max_feature_bytes}); use fewer basis functions or points")
        fitter.bind(data)
        features = {}
        for s in names:
            X = np.asarray(data.point_sets[s], dtype=np.float64)
            if X.ndim != 2 or X.shape[1] != basis.n:
                raise ValueError(f"point set {s!r} has shape {X.shape}; expected (N, {basis.n})")
            features[s] = dense_features(basis, X, fi)
        res = fitter.fit(features)
        coef = np.asarray(res.coef, dtype=np.float64).reshape(-1)
        fitter_name = getattr(fitter, "plugin_name", type(fitter).__name__)
        if coef.size != fi.size + 1 or not np.all(np.isfinite(coef)) or not np.isfinite(float(res.fitness)):
            raise ValueError(f"regressor=fuzzy_bf: fitter={fitter_name} returned no usable coefficients "
                             f"(feasible={res.feasible}, reason={res.reason or 'n/a'}, "
                             f"{coef.size} coefficients, expected {fi.size + 1})")
        fitness = float(res.fitness)
        info = {"regressor": "fuzzy_bf", "fitter": fitter_name, "n_basis": int(basis.size),
                "n_features": int(fi.size), "counts": list(self.config.counts),
                "wrap_mask": basis.wrap_mask.tolist(), "redundancy": self.config.redundancy,
                "fitness": fitness, "feasible": bool(res.feasible), "reason": res.reason,
                "fit_info": dict(res.info)}
        actions = data.arrays.get("actions")
        model = FuzzyBFV(basis, coef, fi, actions=actions, gamma=getattr(data, "gamma", None),
                         info=info)
        pareto = [{"complexity": int(fi.size), "fitness": fitness, "model": model}]
        return RegressionResult(model=model, fitness=fitness, pareto=pareto, info=info, state=None)
