"""The SNGP hill-climbing loop (thesis section 1.4.1, App. B.1/B.2): v1 and v2 models.

One *generation* = depth-wise selection of a node, one successor mutation, incremental
re-evaluation, a fitness evaluation, and the acceptance rule: the change is kept iff the best
fitness did not get worse (new <= old); otherwise it is reverted exactly.

Model forms
-----------
v1 (App. B.1, used with the proxy fitter of chapter 3): every tail node is a candidate model on
its own. The fitter is called on that single node's outputs (a q = 1 feature matrix) for every
re-evaluated tail node; the population's best fitness is the minimum over tail nodes, and the
model is the best tail node (beta_0 + beta_1 p(x) with the fitter's coefficients). The B.2
sanity limits belong to v2 and are not applied in v1 (a candidate with non-finite outputs is
simply infeasible for the fitter).

v2 (App. B.2, s-SNGPL): the model is ``beta_0 + sum_j beta_j p_j(x)`` over up to
``max_features`` features rooted in tail nodes; the fitter returns the coefficients and the
fitness. **Feature rule**: the features are the ``max_features`` highest-positioned tail nodes
that (a) depend on a variable (constant-valued nodes fold into beta_0) and (b) pass the B.2
sanity limits: every output within ``[-value_limit, value_limit]`` (1e8) on every data point and
``range_min <= max - min <= range_max`` (1e-5 .. 1e3) over the data set (all point sets the
fitter reads). A node that breaks a limit is skipped and the next lower tail node is considered,
so the top of the tail acts as the model's output layer and the lower tail as building material
(the depth bound keeps every tail node a valid feature). Columns are stable: when the set
changes, kept features keep their column and an entering feature takes a freed one, so the
fitter sees one changed column (its ``changed`` hint) whenever only one feature changed.
(c) **Independence** (``independence_tol``, default 1e-7; beyond the thesis): a node whose outputs
are a linear combination of the constant and the features above it (relative residual <= tol) is
skipped too. Such a feature adds nothing to the model's span, and a feature set with exactly
dependent columns is singular for the fitter: ModeABC's LP then stalls in HiGHS up to its
iteration cap (measured: condition numbers 1e16-1e21 on most of the slow LPs of a ModeABC
evolution), so skipping it both frees its slot for a useful feature and keeps fits fast. The
test runs on sketches of the outputs (times a fixed Gaussian matrix with 2 max_features + 16
columns, cached per node): an exact linear dependence holds for the sketches as well, and the
test costs microseconds instead of a pass over the data per candidate.
(d) **Smoothness** (``smooth_tol``, off unless the regressor sets ``smooth_jitter``; beyond the
thesis): the population also evaluates every node on a jittered copy of the training states
(private point set ``_jitter``, never shown to the fitter); a node whose outputs move by more
than ``smooth_tol`` times its range between a state and its copy is skipped. Measured on Table
4.2's pendulum data (31x31 grid): without it, SNGP's ModeABC fits use step features built from
huge head constants (e.g. tanh(1.9e4 alpha^2 + ...), 0 on the grid line alpha = 0 and 1 on every
other grid line), and 4000 generations reach fitness 0.76 with 0 % success; with it, 3000
generations reach 5.6-6.0 and 98-100 % (seeds 3 and 0).

With ``coef_bound`` set, a model with some ``|beta_j| > coef_bound`` (j >= 1) counts as
infeasible (fitness inf); B.2 states ``[-1, 1]``, but plain regression needs large weights, so the
default is off.

Stopping: a generation count, a wall-clock deadline (``time.time()``; a run stopped by time is
not bit-for-bit reproducible, since the number of generations depends on machine load), or a
target fitness (stop as soon as the best fitness is <= target).
"""
from __future__ import annotations

import logging
import math
import random
import threading
import time
from dataclasses import dataclass
from typing import Any

import numpy as np

from esrl.regressors.sngp.graph import complexity, model_dict
from esrl.regressors.sngp.mutation import depthwise_node, smut, tournament
from esrl.regressors.sngp.pareto import ParetoArchive
from esrl.regressors.sngp.population import TAIL, Population

log = logging.getLogger("esrl.regressors.sngp")
INF = float("inf")
#: the name of the private point set of jittered training states (smoothness test); point sets
#: whose name starts with "_" are evaluated by the population but never passed to the fitter
JITTER = "_jitter"

#: set by an interrupt (Ctrl-C, see schedule.stop_on_interrupt): every engine stops at the end of
#: its current generation, so the population is consistent and the best model so far is kept
STOP = threading.Event()


@dataclass
class Settings:
    """The part of the regressor configuration the engine needs (picklable)."""

    version: str = "v2"
    max_features: int = 30
    value_limit: float | None = 1e8
    range_min: float | None = 1e-5
    range_max: float | None = 1e3
    coef_bound: float | None = None
    #: v2: a tail node whose outputs are, up to this relative residual, a linear combination of
    #: the constant and the features already chosen is skipped (None: keep dependent features)
    independence_tol: float | None = 1e-7
    #: v2: a tail node whose outputs on the jittered copy of the training states (point set
    #: JITTER, see plugin.py) differ from those on the states themselves by more than this
    #: fraction of its range is skipped (None: no smoothness test)
    smooth_tol: float | None = None
    tournament_size: int = 2
    depth_bias: float = 1.0
    uniform_rate: float = 0.1
    log_interval_s: float | None = 10.0


def _fitness_of(res, coef_bound) -> tuple[float, np.ndarray | None]:
    f = float(res.fitness)
    if not res.feasible or not f == f:
        return INF, None
    coef = np.asarray(res.coef, dtype=np.float64)
    if not np.all(np.isfinite(coef)):
        return INF, None
    if coef_bound is not None and coef.size > 1 and float(np.max(np.abs(coef[1:]))) > coef_bound:
        return INF, None
    return f, coef


class _Span:
    """An orthonormal basis (Gram-Schmidt, re-orthogonalised once) of the constant vector and the
    feature outputs accepted so far, over the stacked data set."""

    def __init__(self, constant: np.ndarray, capacity: int):
        """``constant``: the (sketched) constant vector, the bias column of every model."""
        self.Qt = np.empty((capacity + 1, len(constant)))  # the basis vectors as rows, preallocated
        self.k = 0
        self.add(constant, 0.0)

    def add(self, v: np.ndarray, tol: float) -> bool:
        """Take v into the span unless its residual is <= tol * ||v|| (v dependent); True if taken."""
        vv = float(v @ v)
        if not (0.0 < vv < math.inf) or self.k >= len(self.Qt):
            return False
        Q = self.Qt[:self.k]
        r = v - (Q @ v) @ Q
        r -= (Q @ r) @ Q  # re-orthogonalised once (classical Gram-Schmidt twice is stable)
        rr = float(r @ r)
        if not rr > tol * tol * vv:
            return False
        np.multiply(r, 1.0 / math.sqrt(rr), out=self.Qt[self.k])
        self.k += 1
        return True


class Engine:
    """Hill climbing on one population with one fitter (bound to the data) and one RNG."""

    def __init__(self, pop: Population, fitter, slices: dict[str, slice], settings: Settings,
                 rng: random.Random, variable_names=None, label: str = "", features_hint=None):
        self.pop = pop
        self.fitter = fitter
        self.slices = {k: v for k, v in slices.items() if not k.startswith("_")}
        self.cur = slices.get("current", next(iter(slices.values())))
        self._jit = slices.get(JITTER) if settings.smooth_tol is not None else None
        if self._jit is not None and self._jit.stop - self._jit.start != self.cur.stop - self.cur.start:
            raise ValueError(f"point set {JITTER} must pair with current: {self._jit} vs {self.cur}")
        self.s = settings
        self.rng = rng
        self.variable_names = variable_names
        self.label = label
        self.v1 = settings.version == "v1"
        self.archive = ParetoArchive()
        self.generations = 0
        self.accepted = 0
        self.fit_calls = 0
        self.fitness = INF
        self._sane: list[bool | None] = [None] * pop.L
        # per node: its outputs times a fixed random matrix (the independence test works on these
        # sketches: a linear dependence of outputs is one of their sketches too), cached like _sane
        self._sketch: list[np.ndarray | None] = [None] * pop.L
        n_total = pop.value(0).shape[0]
        m = 2 * settings.max_features + 16
        self._S = (np.random.default_rng(20211).standard_normal((n_total, m)) / math.sqrt(m)
                   if n_total > m else None)
        self._one = self._sketch_of(np.ones(n_total))
        self._dirty: set[int] = set()
        self._last_call: list[int] | None = None
        self.features: list[int] = []
        self.coef: np.ndarray | None = None
        if self.v1:
            self._init_v1()
        else:
            self._init_v2(features_hint)

    # --- fitting --------------------------------------------------------------------------------
    def _call(self, feats: list[int], changed: int | None):
        if feats:
            rows = self.pop.values(feats)
            data = {name: rows[:, sl].T for name, sl in self.slices.items()}
        else:
            data = {name: np.zeros((sl.stop - sl.start, 0)) for name, sl in self.slices.items()}
        self.fit_calls += 1
        try:
            with np.errstate(all="ignore"):
                res = self.fitter.fit(data, changed=changed)
        except Exception as e:  # a fitter must not raise on a candidate; be safe anyway
            log.debug("fitter raised on a candidate: %s", e)
            return INF, None
        return _fitness_of(res, self.s.coef_bound)

    def _fit_single(self, j: int):
        v = self.pop.value(j)
        data = {name: v[sl][:, None] for name, sl in self.slices.items()}
        self.fit_calls += 1
        try:
            with np.errstate(all="ignore"):
                res = self.fitter.fit(data, changed=0)
        except Exception as e:
            log.debug("fitter raised on a candidate: %s", e)
            return INF, None
        return _fitness_of(res, self.s.coef_bound)

    # --- v1 -------------------------------------------------------------------------------------
    def _init_v1(self) -> None:
        pop = self.pop
        self.nodefit = np.full(pop.L, INF)
        self.nodecoef: list[np.ndarray | None] = [None] * pop.L
        for j in range(pop.tail_start, pop.L):
            self.nodefit[j], self.nodecoef[j] = self._fit_single(j)
        self._update_best_v1()
        self._archive_current()

    def _update_best_v1(self) -> None:
        pop = self.pop
        tail = self.nodefit[pop.tail_start:]
        b = int(np.argmin(tail)) + pop.tail_start if tail.size else -1
        self.best_node = b
        self.fitness = float(self.nodefit[b]) if b >= 0 else INF
        self.features = [b] if b >= 0 else []
        self.coef = self.nodecoef[b] if b >= 0 else None

    def _step_v1(self) -> bool:
        pop, rng = self.pop, self.rng
        tail = pop.tail_start
        if rng.random() < self.s.uniform_rate:
            node = rng.randrange(pop.head_start, pop.L)
        else:
            cands = range(tail, pop.L)
            nf = self.nodefit
            root = tournament(cands, lambda a, b: nf[a] < nf[b], self.s.tournament_size, rng)
            node = depthwise_node(pop, root, rng, self.s.depth_bias)
        ch = smut(pop, node, rng)
        if ch is None:
            return False
        kind = pop.kind
        saved = [(j, self.nodefit[j], self.nodecoef[j]) for j in ch.nodes if kind[j] == TAIL]
        for j, _, _ in saved:
            self.nodefit[j], self.nodecoef[j] = self._fit_single(j)
        new_best = float(np.min(self.nodefit[tail:]))
        if new_best <= self.fitness:
            pop.commit(ch)
            self._update_best_v1()
            return True
        pop.revert(ch)
        for j, f, c in saved:
            self.nodefit[j] = f
            self.nodecoef[j] = c
        return False

    # --- v2 -------------------------------------------------------------------------------------
    def _sanity(self, j: int) -> bool:
        row = self.pop.value(j)
        with np.errstate(all="ignore"):
            mx = float(row.max())
            mn = float(row.min())
        if not (math.isfinite(mx) and math.isfinite(mn)):
            return False
        s = self.s
        if s.value_limit is not None and (mx > s.value_limit or mn < -s.value_limit):
            return False
        r = mx - mn
        if s.range_min is not None and r < s.range_min:
            return False
        if s.range_max is not None and r > s.range_max:
            return False
        if self._jit is not None:
            with np.errstate(all="ignore"):
                d = float(np.max(np.abs(row[self._jit] - row[self.cur])))
            if not d <= s.smooth_tol * r:  # also rejects NaN
                return False
        return True

    def _sketch_of(self, v: np.ndarray) -> np.ndarray:
        return v if self._S is None else v @ self._S

    def _node_sketch(self, j: int) -> np.ndarray:
        z = self._sketch[j]
        if z is None:
            z = self._sketch[j] = self._sketch_of(self.pop.value(j))
        return z

    def select_features(self) -> list[int]:
        """The feature rule of the module docstring (increasing positions)."""
        pop = self.pop
        hasvar, sane = pop.hasvar, self._sane
        K = self.s.max_features
        tol = self.s.independence_tol
        basis = _Span(self._one, K) if tol is not None else None
        feats: list[int] = []
        j = pop.L - 1
        lo = pop.tail_start
        while j >= lo and len(feats) < K:
            if hasvar[j]:
                ok = sane[j]
                if ok is None:
                    ok = sane[j] = self._sanity(j)
                if ok and (basis is None or basis.add(self._node_sketch(j), tol)):
                    feats.append(j)
            j -= 1
        feats.reverse()
        return feats

    @staticmethod
    def arrange(new: list[int], old: list[int]) -> list[int]:
        """Order the feature set ``new`` like ``old``: kept features keep their column, entering
        features take the freed columns (in increasing position), extra ones are appended. So a
        feature that enters or leaves changes one column, which lets a fitter warm-start."""
        if new == old:
            return new
        ns = set(new)
        os_ = set(old)
        entering = [j for j in new if j not in os_]
        out: list[int] = []
        e = 0
        for j in old:
            if j in ns:
                out.append(j)
            elif e < len(entering):
                out.append(entering[e])
                e += 1
        out.extend(entering[e:])
        return out

    def _fit_features(self, feats: list[int]):
        changed = None
        last = self._last_call
        if last is not None and last == feats:
            dirty = [k for k, j in enumerate(feats) if j in self._dirty]
            if len(dirty) == 1:
                changed = dirty[0]
        self._dirty.clear()
        self._last_call = feats
        return self._call(feats, changed)

    def _init_v2(self, hint=None) -> None:
        self.features = self.select_features()
        if hint is not None and sorted(int(j) for j in hint) == self.features:
            self.features = [int(j) for j in hint]  # the column order of the saved run
        self._last_call = None
        self.fitness, self.coef = self._fit_features(self.features)
        self._archive_current()

    def _contribution(self, k: int) -> float:
        if self.coef is None:
            return 0.0
        row = self.pop.value(self.features[k])[self.cur]
        return abs(float(self.coef[k + 1])) * float(row.std())

    def _step_v2(self) -> bool:
        pop, rng = self.pop, self.rng
        feats = self.features
        if not feats or rng.random() < self.s.uniform_rate:
            node = rng.randrange(pop.head_start, pop.L)
        else:
            contrib: dict[int, float] = {}

            def c(k):
                if k not in contrib:
                    contrib[k] = self._contribution(k)
                return contrib[k]

            k = tournament(range(len(feats)), lambda a, b: c(a) > c(b), self.s.tournament_size, rng)
            node = depthwise_node(pop, feats[k], rng, self.s.depth_bias)
        ch = smut(pop, node, rng)
        if ch is None:
            return False
        sane, sketch = self._sane, self._sketch
        saved_sane = [(sane[j], sketch[j]) for j in ch.nodes]
        for j in ch.nodes:
            sane[j] = None
            sketch[j] = None
        self._dirty.update(ch.nodes)
        ch_nodes = set(ch.nodes)
        new_feats = self.arrange(self.select_features(), feats)
        if new_feats == feats and not any(j in ch_nodes for j in feats):
            pop.commit(ch)
            return True  # the model did not change: same fitness, accept (neutral move)
        f, coef = self._fit_features(new_feats)
        if f <= self.fitness:
            pop.commit(ch)
            self.features, self.coef, self.fitness = new_feats, coef, f
            return True
        pop.revert(ch)
        reject = getattr(self.fitter, "reject", None)  # duck-typed third-party fitters may lack it
        if reject is not None:
            reject()
        for j, (v, z) in zip(ch.nodes, saved_sane):
            sane[j] = v
            sketch[j] = z
        self._dirty.update(ch.nodes)
        return False

    # --- loop -----------------------------------------------------------------------------------
    def step(self) -> bool:
        acc = self._step_v1() if self.v1 else self._step_v2()
        self.generations += 1
        if acc:
            self.accepted += 1
            self._archive_current()
        return acc

    def state(self) -> dict[str, Any]:
        """Population snapshot plus the model's feature columns (for an exact restart)."""
        st = self.pop.state()
        st["features"] = [int(j) for j in self.features]
        return st

    def current_complexity(self) -> int:
        if self.coef is None:
            return 1
        return complexity([self.pop.size[j] for j in self.features], self.coef)

    def current_model(self) -> dict[str, Any]:
        coef = self.coef if self.coef is not None else np.zeros(len(self.features) + 1)
        return model_dict(self.pop, self.features, coef, self.fitness, self.variable_names)

    def _archive_current(self) -> None:
        if self.coef is None or not math.isfinite(self.fitness):
            return
        c = self.current_complexity()
        self.archive.add(c, self.fitness, self.current_model)

    def run(self, generations: int | None, deadline: float | None = None,
            target: float | None = None) -> str:
        """Evolve until a stopping rule fires; returns which: generations|time|target|interrupted."""
        interval = self.s.log_interval_s
        next_log = time.time() + interval if interval else None
        g = 0
        while True:
            if STOP.is_set():
                return "interrupted"
            if target is not None and self.fitness <= target:
                return "target"
            if generations is not None and g >= generations:
                return "generations"
            now = time.time() if (deadline is not None or next_log is not None) else 0.0
            if deadline is not None and now >= deadline:
                return "time"
            if next_log is not None and now >= next_log:
                log.info("sngp%s generation %d: best fitness %.6g (%d accepted, %d node evaluations)",
                         self.label, self.generations, self.fitness, self.accepted, self.pop.n_evals)
                next_log = now + interval
            self.step()
            g += 1
