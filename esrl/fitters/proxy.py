"""``fitter=proxy``: the proxy-function fitness of section 3.1.3, (3.7)-(3.10).

The candidate is one expression P (q = 1); the regressor evaluates it on the point set
``next_all``: P(f(x_i, u_j)) for every training state x_i and action u_j, (N*M, 1) in state-major
order (row i*M + j). The data holds the order classes o of the true Bellman right-hand side
(array ``order`` (N, M), 0 = best, tied values share a class; :meth:`ProxyFitter.order_classes`
computes them from an RHS table), the training states (point set ``current``), the goal
(point set ``goal``) and the state box (arrays ``state_low``, ``state_high``; optional
``wrap_mask`` marks periodic dimensions).

Candidate classes o' come from the P values by the same tie rule as the data (leader rule with an
absolute tolerance ``tie_tol``: a class starts at the largest remaining value and holds every value
within tie_tol of it), so o'_j = 0  <=>  P_j >= max_l P_l - tie_tol.

    fitness(P) = sum_i w(x_i) sum_j (fn(j) + fp(j))                                   (3.8)
    fn(j) = 1 + 0.1 dist(j)  if o_j = 0 and o'_j != 0, else 0                          (3.9)
    fp(j) = 1                if o_j != 0 and o'_j = 0, else 0                          (3.10)
    dist(j) = min(|P(f(x, u^k)) - P(f(x, u^j))|, 1.0)

(minimised; no normalisation). The reference action u^k (ERRATA chapter 3): "the truly best
action". Read literally, u^k and u^j are then both in the true best class, so with a unique best
action dist = 0; with several truly best actions u^k is taken as the one P rates highest (the
truly best state P "comes closest to getting right"). ``dist_reference="candidate_best"``
instead uses the candidate's own best action u^k = argmax_l P_l (dist = how far P underrates the
truly best state), which keeps the refinement active for unique best actions; the default follows
the ERRATA.

Weights (ERRATA): states are scaled to [0, 1] per dimension with the state box,
w(x_i) = 1 / ||s(x_i) - s(x_des)||^2 (periodic dimensions use the wrapped difference when the data
has ``wrap_mask``); a sample at the goal gets the weight of the sample nearest to the goal (the
largest other weight; 1 if every sample is the goal).

``coverage(features)`` (used by the Hybrid derivers): sample i is "successfully fitted" when every
action in the candidate's best class o' = 0 belongs to the true best class o = 0 (so any tie-break
among P's maximisers picks a truly best action; equivalently, sample i has no false positive) and
P is finite on that sample.
"""
from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np

from esrl.fitters.base import FitData, Fitter, FitResult
from esrl.fitters.mse import failure, take
from esrl.registry import ConfigError, register

log = logging.getLogger(__name__)

DIST_REFERENCES = ("true_best", "candidate_best")
GOAL_TOL = 1e-12


@dataclass
class ProxyConfig:
    #: values within this absolute tolerance of a class leader share its order class
    tie_tol: float = 1e-9
    #: the action u^k of dist(j): "true_best" (ERRATA) or "candidate_best" (argmax of P)
    dist_reference: str = "true_best"
    #: upper bound of dist(j) (thesis: 1.0)
    dist_cap: float = 1.0
    #: factor of dist(j) in fn(j) (thesis: 0.1)
    dist_weight: float = 0.1
    #: w(x) = 1 / ||s(x) - s(x_des)||^weight_power (ERRATA / thesis: 2). Beyond the thesis: on
    #: magman (Table 3.3) the 2 makes the few samples next to the goal weigh ~1e4 against 1-10
    #: elsewhere, and the fittest proxy was right only there; 1 or 0 (uniform) spread the fitness.
    weight_power: float = 2.0

    def __post_init__(self) -> None:
        if not self.tie_tol >= 0:
            raise ConfigError(f"tie_tol = {self.tie_tol} is invalid: must be >= 0")
        if self.dist_reference not in DIST_REFERENCES:
            raise ConfigError(f"dist_reference = {self.dist_reference!r} is invalid; valid: "
                              f"{', '.join(DIST_REFERENCES)}")
        if not self.weight_power >= 0:
            raise ConfigError(f"weight_power = {self.weight_power} is invalid: must be >= 0 (thesis: 2)")
        if not self.dist_cap >= 0 or not self.dist_weight >= 0:
            raise ConfigError(f"dist_cap = {self.dist_cap}, dist_weight = {self.dist_weight} are invalid: "
                              f"both must be >= 0")


@register("fitter", "proxy", config=ProxyConfig)
class ProxyFitter(Fitter):
    needs = ("next_all", "current", "goal")
    #: ``annotate`` adds these to the fitted model's capabilities (the Hybrid derivers need them)
    adds_capabilities = frozenset({"coverage"})
    needs_arrays = ("order", "state_low", "state_high")
    adds_capabilities = frozenset({"coverage"})  # annotate(): the flags C of Algorithm 5

    @property
    def who(self) -> str:
        return f"fitter={self.plugin_name}"

    @staticmethod
    def order_classes(rhs: np.ndarray, tie_tol: float = 1e-9) -> np.ndarray:
        """(N, M) table of values (higher is better) -> (N, M) int order classes, 0 = best.

        Leader rule per row: sort descending; a value more than ``tie_tol`` below the current
        class leader starts the next class and becomes its leader.
        """
        R = np.asarray(rhs, dtype=np.float64)
        if R.ndim != 2:
            raise ValueError(f"order_classes: expected an (N, M) table, got shape {R.shape}")
        N, M = R.shape
        idx = np.argsort(-R, axis=1, kind="stable")
        S = np.take_along_axis(R, idx, axis=1)
        cls_sorted = np.zeros((N, M), dtype=np.int64)
        if M:
            leader = S[:, 0].copy()
            cls = np.zeros(N, dtype=np.int64)
            for k in range(1, M):
                new = S[:, k] < leader - tie_tol
                cls = cls + new
                leader = np.where(new, S[:, k], leader)
                cls_sorted[:, k] = cls
        out = np.empty_like(cls_sorted)
        np.put_along_axis(out, idx, cls_sorted, axis=1)
        return out

    @staticmethod
    def goal_weights(X: np.ndarray, goal: np.ndarray, low: np.ndarray, high: np.ndarray,
                     wrap_mask: np.ndarray | None = None, power: float = 2.0) -> np.ndarray:
        """w(x_i) = 1 / ||s(x_i) - s(x_des)||^power on [0, 1]-scaled states; goal samples: max other w."""
        span = np.asarray(high, float) - np.asarray(low, float)
        if np.any(~(span > 0)):
            raise ValueError(f"fitter=proxy: state box must have high > low, got low={low}, high={high}")
        d = (np.asarray(X, float) - np.asarray(goal, float).reshape(1, -1)) / span
        if wrap_mask is not None:
            wm = np.asarray(wrap_mask, dtype=bool).reshape(-1)
            d[:, wm] -= np.round(d[:, wm])
        d2 = np.sum(d ** 2, axis=1)
        at_goal = d2 <= GOAL_TOL ** 2
        w = np.empty(len(d2))
        w[~at_goal] = d2[~at_goal] ** (-0.5 * power)
        w[at_goal] = w[~at_goal].max() if np.any(~at_goal) else 1.0
        return w

    def bind(self, data: FitData) -> None:
        super().bind(data)
        order = np.asarray(data.arrays["order"])
        if order.ndim != 2:
            raise ValueError(f"{self.who}: array order must be (N, M), got shape {order.shape}")
        self.N, self.M = order.shape
        if len(data.point_sets["current"]) != self.N:
            raise ValueError(f"{self.who}: order has {self.N} rows for {len(data.point_sets['current'])} states")
        if len(data.point_sets["next_all"]) != self.N * self.M:
            raise ValueError(f"{self.who}: point set next_all has {len(data.point_sets['next_all'])} states; "
                             f"expected N*M = {self.N * self.M}")
        self.best_true = order == 0
        self.w = self.goal_weights(data.point_sets["current"], data.point_sets["goal"], data.arrays["state_low"],
                                   data.arrays["state_high"], data.arrays.get("wrap_mask"),
                                   self.config.weight_power)

    def _values(self, features: dict[str, np.ndarray]) -> np.ndarray | None:
        """(N, M) proxy values, or None when the candidate is not one expression (q != 1)."""
        P = take(features, "next_all", self.N * self.M, self.who)
        if P.shape[1] != 1:
            return None
        return P.reshape(self.N, self.M)

    def _candidate_best(self, P: np.ndarray) -> np.ndarray:
        return P >= P.max(axis=1, keepdims=True) - self.config.tie_tol

    def fit(self, features: dict[str, np.ndarray], changed: int | None = None) -> FitResult:
        cfg = self.config
        P = self._values(features)
        if P is None:
            q = np.shape(features["next_all"])[1] if np.ndim(features["next_all"]) == 2 else 1
            return failure(self.who, 1, f"the proxy candidate is one expression; got {q} feature columns")
        if not np.all(np.isfinite(P)):
            return failure(self.who, 1, "non-finite proxy values (nan/inf)")
        cand = self._candidate_best(P)
        fn = self.best_true & ~cand
        fp = ~self.best_true & cand
        if cfg.dist_reference == "true_best":
            ref = np.where(self.best_true, P, -np.inf).max(axis=1, keepdims=True)
        else:
            ref = P.max(axis=1, keepdims=True)
        dist = np.minimum(np.abs(ref - P), cfg.dist_cap)
        per_sample = np.sum(np.where(fn, 1.0 + cfg.dist_weight * dist, 0.0), axis=1) + np.sum(fp, axis=1)
        fitness = float(self.w @ per_sample)
        covered = ~np.any(fp, axis=1)
        return FitResult(coef=np.array([0.0, 1.0]), fitness=fitness,
                         info={"n_fn": int(fn.sum()), "n_fp": int(fp.sum()), "coverage": float(covered.mean())
                               if self.N else 1.0, "per_sample": per_sample})

    def coverage(self, features: dict[str, np.ndarray]) -> np.ndarray:
        """(N,) bool: the candidate's best class lies inside the true best class (module doc)."""
        P = self._values(features)
        if P is None:
            return np.zeros(self.N, dtype=bool)
        finite = np.all(np.isfinite(P), axis=1)
        Pz = np.where(finite[:, None], P, 0.0)
        fp = ~self.best_true & self._candidate_best(Pz)
        return finite & ~np.any(fp, axis=1)

    def annotate(self, model, data: FitData) -> None:
        """Attach the coverage flags C of Algorithm 5 to the fitted model (called by the pipeline).

        C = :meth:`coverage` of P = ``model.value`` on the point set ``next_all``; sets
        ``model.coverage`` (N,) bool, ``model.coverage_states`` (N, n) (the training states,
        point set ``current``), adds ``"coverage"`` to ``model.capabilities`` and stores both
        (as JSON lists) and the coverage ratio in ``model.info`` so they survive model.json.
        """
        self.bind(data)
        P = np.asarray(model.value(data.point_sets["next_all"]), dtype=np.float64).reshape(-1, 1)
        C = self.coverage({"next_all": P})
        attach_coverage(model, C, data.point_sets["current"])


def attach_coverage(model, covered: np.ndarray, states: np.ndarray) -> None:
    """Set model.coverage / coverage_states / capabilities and mirror them in model.info."""
    C = np.asarray(covered, dtype=bool).reshape(-1)
    S = np.asarray(states, dtype=np.float64)
    model.coverage = C
    model.coverage_states = S
    model.capabilities = frozenset(model.capabilities) | {"coverage"}
    info = getattr(model, "info", None)
    if isinstance(info, dict):
        info["coverage"] = C.tolist()
        info["coverage_states"] = S.tolist()
        info["coverage_ratio"] = float(C.mean()) if len(C) else 1.0
