"""Fuzzy (triangular, multilinear) approximator of the V-function, thesis section 1.3.2, (1.5).

``V(x) = theta^T phi(x)`` where ``phi`` are normalised triangular basis functions centred on an
equidistant grid of ``b_i`` points per state dimension. In one dimension ``phi_k`` is the hat
function of the node ``s_k``; in n dimensions ``phi`` is the product of the per-dimension hats,
so ``V`` is the piecewise multilinear interpolant of the node values ``theta`` and at most
``2^n`` basis functions are non-zero at any point.

Box and clipping
    A non-wrapped dimension has ``b_i`` nodes ``low + k h``, ``k = 0..b_i-1``,
    ``h = (high - low) / (b_i - 1)``, both bounds included. A state outside ``[low, high]`` is
    clipped to the box before evaluation, so ``V`` is constant outside the box along that
    dimension (and its gradient there is zero).

Wrapped (periodic) dimensions
    Thesis Table 2.1 uses 21 points on ``[-pi, pi]`` for the pendulum angle: equidistant and
    including both ends, although ``-pi`` and ``pi`` are the same physical angle. We keep that
    placement -- ``b_i`` points ``low + k h`` with ``h = (high - low) / (b_i - 1)`` -- and *tie*
    the two end nodes: they are one basis function and one parameter. The dimension therefore
    has ``b_i - 1`` distinct nodes ``low + k h``, ``k = 0..b_i-2``, and the interpolation is
    periodic with period ``high - low``: the cell between the last distinct node and ``high``
    interpolates between that node and node 0. Any real coordinate is accepted (it is reduced
    modulo the period), ``V(low) == V(high)`` exactly, and V is continuous across the seam.
    Hence for the pendulum grid [21, 21] the basis has ``20 * 21 = 420`` parameters, not 441;
    :meth:`TriangularBasis.full_grid` lists the thesis' 441 sample points with the index of
    the parameter each one uses (the two end rows share parameters).

Node ordering is C order over the per-dimension node indices (the last state dimension varies
fastest), i.e. ``centers == meshgrid(*axes, indexing="ij")`` flattened.
"""
from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import scipy.sparse as sp

from esrl.models.base import VModel


def check_grid_counts(counts, name: str = "counts") -> list[int]:
    """Grid points per state dimension as ints; ConfigError naming the bad entry (each must be >= 2)."""
    from esrl.registry import ConfigError

    counts = list(counts)
    if not counts:
        raise ConfigError(f"{name} = [] is invalid: give the number of grid points per state dimension")
    for i, c in enumerate(counts):
        if isinstance(c, bool) or int(c) != c or c < 2:
            raise ConfigError(f"{name}[{i}] = {c} is invalid: every count must be an integer >= 2 "
                              f"({name} = {counts})")
    return [int(c) for c in counts]

_FORMAT = "esrl.fuzzy_v/1"


class TriangularBasis:
    """Normalised triangular basis functions on an equidistant (partly periodic) grid."""

    def __init__(self, low, high, counts, wrap_mask=None):
        low = np.asarray(low, dtype=np.float64).reshape(-1)
        high = np.asarray(high, dtype=np.float64).reshape(-1)
        counts_arr = np.asarray(counts).reshape(-1)
        n = low.size
        if wrap_mask is None:
            wrap_mask = np.zeros(n, dtype=bool)
        wrap = np.asarray(wrap_mask, dtype=bool).reshape(-1)
        if not (high.size == n and counts_arr.size == n and wrap.size == n) or n == 0:
            raise ValueError(f"TriangularBasis: low ({low.size}), high ({high.size}), counts "
                             f"({counts_arr.size}) and wrap_mask ({wrap.size}) must have the same "
                             f"non-zero length")
        if not np.all(np.isfinite(low)) or not np.all(np.isfinite(high)):
            raise ValueError(f"TriangularBasis: box bounds must be finite, got low={low.tolist()}, "
                             f"high={high.tolist()}")
        bad = np.nonzero(~(high > low))[0]
        if bad.size:
            i = int(bad[0])
            raise ValueError(f"TriangularBasis: dimension {i} has an empty box [{low[i]}, {high[i]}]; "
                             f"need low < high")
        if not np.all(counts_arr == np.round(counts_arr)) or np.any(counts_arr < 2):
            raise ValueError(f"TriangularBasis: counts = {counts_arr.tolist()} invalid; every count "
                             f"must be an integer >= 2")
        self.low, self.high, self.wrap_mask = low, high, wrap
        self.counts = counts_arr.astype(np.int64)
        self.n = n
        self.step = (high - low) / (self.counts - 1)
        self.period = high - low  # used for wrapped dimensions only
        #: distinct nodes (= parameters) per dimension; wrapped dims tie the two end nodes
        self.n_nodes = self.counts - wrap.astype(np.int64)
        strides = np.ones(n, dtype=np.int64)
        for d in range(n - 2, -1, -1):
            strides[d] = strides[d + 1] * self.n_nodes[d + 1]
        self.strides = strides
        self.size = int(np.prod(self.n_nodes))
        self.n_corners = 2 ** n

    # --- grid -----------------------------------------------------------------------------------
    @property
    def axes(self) -> list[np.ndarray]:
        """Distinct node coordinates per dimension (a wrapped dim omits ``high``)."""
        return [self.low[d] + self.step[d] * np.arange(self.n_nodes[d]) for d in range(self.n)]

    @property
    def centers(self) -> np.ndarray:
        """(N, n) node coordinates s_i, the centres of the basis functions, in parameter order."""
        mesh = np.meshgrid(*self.axes, indexing="ij")
        return np.stack([m.reshape(-1) for m in mesh], axis=1)

    def full_grid(self) -> tuple[np.ndarray, np.ndarray]:
        """The thesis sample grid with all ``prod(counts)`` points (wrapped ends included).

        Returns ``(points (prod(counts), n), index (prod(counts),))`` where ``index`` is the
        parameter used by each point (a point at ``high`` of a wrapped dim maps to ``low``'s).
        """
        axes = [self.low[d] + self.step[d] * np.arange(self.counts[d]) for d in range(self.n)]
        mesh = np.meshgrid(*axes, indexing="ij")
        pts = np.stack([m.reshape(-1) for m in mesh], axis=1)
        kmesh = np.meshgrid(*[np.arange(c) for c in self.counts], indexing="ij")
        index = np.zeros(pts.shape[0], dtype=np.int64)
        for d in range(self.n):
            k = kmesh[d].reshape(-1)
            if self.wrap_mask[d]:
                k = k % self.n_nodes[d]
            index += k * self.strides[d]
        return pts, index

    # --- location -------------------------------------------------------------------------------
    def _locate(self, X: np.ndarray):
        """Per dimension: lower/upper node index, fractional position, and 'inside the box'."""
        X = np.asarray(X, dtype=np.float64)
        if X.ndim != 2 or X.shape[1] != self.n:
            raise ValueError(f"expected states of shape (B, {self.n}), got {X.shape}")
        t = (X - self.low) / self.step
        inside = np.ones(X.shape, dtype=bool)
        cells = self.counts - 1  # number of cells per dim (periodic: equals n_nodes)
        if self.wrap_mask.any():
            w = self.wrap_mask
            t[:, w] = np.mod(t[:, w], cells[w])
        nw = ~self.wrap_mask
        if nw.any():
            tn = t[:, nw]
            inside[:, nw] = (tn >= 0.0) & (tn <= cells[nw])
            t[:, nw] = np.clip(tn, 0.0, cells[nw])
        with np.errstate(invalid="ignore"):
            lo = np.floor(t)
        lo = np.nan_to_num(lo, nan=0.0)
        lo = np.clip(lo, 0, cells - 1).astype(np.int64)
        frac = t - lo
        hi = lo + 1
        if self.wrap_mask.any():
            w = self.wrap_mask
            hi[:, w] = np.mod(hi[:, w], self.n_nodes[w])
        return lo, hi, frac, inside

    def _corner_table(self, lo, hi, frac):
        """(B, 2^n) column indices and weights of the non-zero basis functions."""
        B = lo.shape[0]
        cols = np.zeros((B, 1), dtype=np.int64)
        wts = np.ones((B, 1), dtype=np.float64)
        for d in range(self.n):
            s = self.strides[d]
            f = frac[:, d:d + 1]
            cols = np.concatenate((cols + lo[:, d:d + 1] * s, cols + hi[:, d:d + 1] * s), axis=1)
            wts = np.concatenate((wts * (1.0 - f), wts * f), axis=1)
        return cols, wts

    def corners(self, X: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(cols, weights)``, both (B, 2^n): the non-zero entries of each row of phi(X)."""
        lo, hi, frac, _ = self._locate(X)
        return self._corner_table(lo, hi, frac)

    def weights(self, X: np.ndarray) -> sp.csr_matrix:
        """phi(X) as a (B, N) CSR matrix with exactly 2^n stored entries per row (some may be 0).

        For a wrapped dimension with ``counts == 2`` (one distinct node) two entries of a row can
        share a column; they are summed on use, as scipy does for duplicate entries.
        """
        cols, wts = self.corners(X)
        B, K = cols.shape
        indptr = np.arange(0, B * K + 1, K, dtype=np.int64)
        return sp.csr_matrix((wts.reshape(-1), cols.reshape(-1), indptr), shape=(B, self.size))

    def _row_chunks(self, B: int):
        """Row blocks holding about 2^22 corner entries each, to bound temporary memory."""
        step = max(1024, (1 << 22) // self.n_corners)
        for s in range(0, B, step):
            yield slice(s, min(B, s + step))

    def interpolate(self, X: np.ndarray, theta: np.ndarray) -> np.ndarray:
        """theta^T phi(x) for every row of X: (B,). Evaluated in row blocks (bounded memory)."""
        X = np.asarray(X, dtype=np.float64)
        theta = np.asarray(theta, dtype=np.float64)
        out = np.empty(X.shape[0] if X.ndim == 2 else 0, dtype=np.float64)
        if X.ndim != 2 or X.shape[0] == 0:
            self._locate(X)  # raises on a bad shape
            return out
        for rows in self._row_chunks(X.shape[0]):
            cols, wts = self.corners(X[rows])
            out[rows] = np.einsum("bk,bk->b", wts, theta[cols])
        return out

    def gradient(self, X: np.ndarray, theta: np.ndarray) -> np.ndarray:
        """Gradient of the multilinear interpolant (B, n), valid almost everywhere.

        On a grid line the cell on the upper side is used (one-sided derivative). Along a
        non-wrapped dimension the derivative is 0 outside the box (V is clipped there).
        """
        X = np.asarray(X, dtype=np.float64)
        theta = np.asarray(theta, dtype=np.float64)
        if X.ndim == 2 and X.shape[0] > next(self._row_chunks(X.shape[0])).stop:
            return np.concatenate([self.gradient(X[rows], theta) for rows in self._row_chunks(X.shape[0])])
        lo, hi, frac, inside = self._locate(X)
        G = np.empty(frac.shape, dtype=np.float64)
        for d in range(self.n):
            f1 = frac.copy()
            f1[:, d] = 1.0
            c1, w1 = self._corner_table(lo, hi, f1)
            f0 = frac.copy()
            f0[:, d] = 0.0
            c0, w0 = self._corner_table(lo, hi, f0)
            v1 = np.einsum("bk,bk->b", w1, theta[c1])
            v0 = np.einsum("bk,bk->b", w0, theta[c0])
            G[:, d] = (v1 - v0) / self.step[d]
        G[~inside] = 0.0
        return G

    # --- data -------------------------------------------------------------------------------------
    def to_dict(self) -> dict[str, Any]:
        return {"low": self.low.tolist(), "high": self.high.tolist(),
                "counts": self.counts.tolist(), "wrap_mask": self.wrap_mask.tolist()}

    def __repr__(self) -> str:
        return (f"TriangularBasis(low={self.low.tolist()}, high={self.high.tolist()}, "
                f"counts={self.counts.tolist()}, wrap_mask={self.wrap_mask.tolist()}, N={self.size})")


class FuzzyV(VModel):
    """V(x) = theta^T phi(x) over a :class:`TriangularBasis` (thesis (1.5)).

    ``actions`` is the discrete action set U (M, m) the model was learned on (used by the
    baseline deriver); ``gamma`` the discount factor it was learned with (informative).
    """

    capabilities = frozenset({"value", "grad"})
    #: file name the run pipeline saves this model under
    default_filename = "fuzzy_v.npz"

    def __init__(self, basis: TriangularBasis, theta, actions=None, gamma: float | None = None,
                 info: dict | None = None):
        theta = np.asarray(theta, dtype=np.float64).reshape(-1)
        if theta.size != basis.size:
            raise ValueError(f"theta has {theta.size} entries; the basis has {basis.size} parameters")
        self.basis = basis
        self.theta = theta
        self.actions = None if actions is None else np.atleast_2d(np.asarray(actions, dtype=np.float64))
        self.gamma = None if gamma is None else float(gamma)
        self.info = dict(info or {})

    @property
    def n_states(self) -> int:
        return self.basis.n

    @property
    def centers(self) -> np.ndarray:
        return self.basis.centers

    def _states(self, x):
        x = np.asarray(x, dtype=np.float64)
        single = x.ndim == 1
        return x.reshape(-1, self.basis.n), single

    def value(self, x: np.ndarray) -> np.ndarray:
        X, single = self._states(x)
        v = self.basis.interpolate(X, self.theta)
        return v[0] if single else v

    def grad(self, x: np.ndarray) -> np.ndarray:
        X, single = self._states(x)
        g = self.basis.gradient(X, self.theta)
        return g[0] if single else g

    def samples(self, include_tied: bool = False) -> tuple[np.ndarray, np.ndarray]:
        """(states, values) at the grid nodes; ``include_tied`` lists the thesis' full grid."""
        if include_tied:
            pts, index = self.basis.full_grid()
            return pts, self.theta[index]
        return self.basis.centers, self.theta.copy()

    # --- persistence: plain numbers only (npz or json), never pickle --------------------------
    def to_dict(self) -> dict[str, Any]:
        return {"format": _FORMAT, "basis": self.basis.to_dict(), "theta": self.theta.tolist(),
                "actions": None if self.actions is None else self.actions.tolist(),
                "gamma": self.gamma}

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> "FuzzyV":
        if d.get("format") != _FORMAT:
            raise ValueError(f"not a fuzzy V model (format {d.get('format')!r}, expected {_FORMAT!r})")
        b = d["basis"]
        basis = TriangularBasis(b["low"], b["high"], b["counts"], b["wrap_mask"])
        return cls(basis, d["theta"], d.get("actions"), d.get("gamma"))

    def save(self, path: str | Path) -> Path:
        """Write to ``path``: JSON if it ends with ``.json``, else a numpy ``.npz``."""
        path = Path(path)
        if path.suffix == ".json":
            from esrl.io.atomic import atomic_binary_file

            with atomic_binary_file(path) as fh:
                fh.write(json.dumps(self.to_dict()).encode())
            return path
        arrays = {"format": np.array(_FORMAT), "low": self.basis.low, "high": self.basis.high,
                  "counts": self.basis.counts, "wrap_mask": self.basis.wrap_mask,
                  "theta": self.theta,
                  "gamma": np.array(np.nan if self.gamma is None else self.gamma)}
        if self.actions is not None:
            arrays["actions"] = self.actions
        from esrl.io.atomic import atomic_binary_file

        with atomic_binary_file(path) as fh:  # keep the exact name (np.savez would append .npz)
            np.savez(fh, **arrays)
        return path

    @classmethod
    def load(cls, path: str | Path) -> "FuzzyV":
        path = Path(path)
        if path.suffix == ".json":
            return cls.from_dict(json.loads(path.read_text()))
        with np.load(path, allow_pickle=False) as z:
            if str(z["format"]) != _FORMAT:
                raise ValueError(f"{path}: not a fuzzy V model (format {str(z['format'])!r})")
            basis = TriangularBasis(z["low"], z["high"], z["counts"], z["wrap_mask"])
            gamma = float(z["gamma"])
            actions = z["actions"] if "actions" in z.files else None
            return cls(basis, z["theta"], actions, None if np.isnan(gamma) else gamma)

    def __repr__(self) -> str:
        m = None if self.actions is None else self.actions.shape[0]
        return f"FuzzyV(N={self.basis.size}, n={self.basis.n}, M={m}, gamma={self.gamma})"
