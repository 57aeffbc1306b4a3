"""``regressor=sngp``: Single Node Genetic Programming (thesis section 1.4.1 and Appendix B).

Versions (App. B): ``v1`` (partitioned head/tail population, depth-wise selection, one expression
as the model), ``v2`` (s-SNGPL: a linear model over up to ``max_features`` tail-rooted features,
epochs of parallel threads), ``v3`` (v2 with the Algorithm 8 schedule of epochs and threads).
See :mod:`.population`, :mod:`.mutation`, :mod:`.evolve` and :mod:`.schedule` for the details
and the readings of the thesis that they document.

Generations and threads per version:

- v1/v2: ``generations`` is the length of one epoch (per thread); ``epochs`` epochs of
  ``threads`` threads each. ``generations = None`` runs until the time budget / target.
- v3: ``generations`` is G_max and ``threads`` is T_max of Algorithm 8 (``epochs`` is unused).

Population size: ``population_size`` counts every node (terminals included). The function nodes
are split head:tail = ``head_ratio`` : 1 (thesis 1:2, i.e. ``head_ratio = 0.5``).

After the run the best model is pruned (``prune_tol``): features are removed greedily (each
step removes the feature whose removal hurts least) while the fitness stays within
``f_best + prune_tol * (f_null - f_best)``, where ``f_null`` is the fitness of the
intercept-only model (for MSE: the R^2 loss is at most ``prune_tol``); ``prune_tol = 0`` removes
only features that do not change the fitness at all, ``None`` disables pruning. With pruning on,
an intercept smaller than 1e-9 times the model's output scale is set to 0.
"""
from __future__ import annotations

import logging
import math
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from esrl.fitters.lp import robust_solves, start_fit, time_limit_hits
from esrl.models.functions import available as available_functions
from esrl.models.functions import function_set
from esrl.registry import ConfigError, register
from esrl.regressors.base import RegressionResult, Regressor
from esrl.regressors.sngp.blas import single_blas_thread
from esrl.regressors.sngp.evolve import JITTER, Engine, Settings
from esrl.regressors.sngp.graph import build_model, complexity, model_dict, scaled_inputs, unscale_inputs
from esrl.regressors.sngp.population import Population
from esrl.regressors.sngp.schedule import Context, run_schedule, thread_rng

log = logging.getLogger("esrl.regressors.sngp")

VERSIONS = ("v1", "v2", "v3")
#: ``input_scale`` values (see SNGPConfig.input_scale)
INPUT_SCALES = ("extent",)
#: ``select`` values (see SNGPConfig.select)
SELECTS = ("fitness", "closed_loop")
#: spawn-key tag of the seeds of restarts 1, 2, ... (restart 0 uses the run's seed itself)
RESTART_TAG = 0x7E57A27
#: chapter 5 (Tables 5.2/5.4) elementary functions of the tail partition
CH5_TAIL = ["add", "sub", "mul", "square", "cube", "quart", "logistic3", "bent_general"]
#: the head partition: arithmetic with protected division, plus the tail set
CH5_HEAD = ["add", "sub", "mul", "div"] + [f for f in CH5_TAIL if f not in ("add", "sub", "mul")]


@dataclass
class SNGPConfig:
    version: str = "v3"
    population_size: int = 1000
    head_ratio: float = 0.5
    head_functions: list[str] = field(default_factory=lambda: list(CH5_HEAD))
    tail_functions: list[str] = field(default_factory=lambda: list(CH5_TAIL))
    constants: list[float] = field(default_factory=lambda: [0.0, 1.0, 2.0, 3.0])
    max_features: int = 30
    max_depth: int = 5
    #: v3: G_max. The default keeps the default run (ESRL on the pendulum) within a few minutes;
    #: the thesis settings (Tables 5.2/5.4: 1500, 5.6: 2000, 4.1: 500) are in the bench/combo presets
    generations: int | None = 300
    epochs: int = 1
    threads: int = 10
    workers: int = 1
    time_budget_s: float | None = None
    target_fitness: float | None = None
    coef_bound: float | None = None
    #: v2: skip a feature that is a linear combination (relative residual <= tol) of the constant
    #: and the features above it; null keeps dependent features (beyond the thesis, see evolve.py)
    independence_tol: float | None = 1e-7
    #: v2/v3 smoothness test (beyond the thesis, see :func:`jitter_points`): every training state
    #: gets a copy moved by up to ``smooth_jitter`` times the data's extent per dimension (uniform,
    #: fixed per seed), and a feature whose outputs move by more than ``smooth_tol`` times its
    #: range between a state and its copy is skipped like one breaking a B.2 limit; null: off
    smooth_jitter: float | None = None
    smooth_tol: float = 0.25
    #: null: SNGP's variables are the raw states (the thesis). "extent" (beyond the thesis): each
    #: variable is mapped affinely onto [-1, 1] by the min/max of the training states before the
    #: evolution, z = (x - mid) / half-extent, and the final model is rewritten in the raw
    #: variables (exact, see graph.unscale_inputs). Why: with raw pendulum states (|omega| <= 30)
    #: powers such as omega^3 break the B.2 range limit 1e3 and products of variables of very
    #: different sizes dominate; fixed polynomial bases in the scaled variables were the one
    #: setting that reached the thesis' success rates with ModeABC (docs/session5/sngp_modeabc.md)
    input_scale: str | None = None
    #: independent SNGP runs (beyond the thesis, which makes one): restart 0 is the run of
    #: ``seed`` itself (so ``restarts = 1`` is the plain run), restart r >= 1 runs the same
    #: schedule from its own fresh population and random stream (seed derived from (seed, r)).
    #: The kept model is chosen by ``select``
    restarts: int = 1
    #: how the model is picked among the restarts' final models: "fitness" (the lowest fitness,
    #: the thesis' criterion) or "closed_loop" (beyond the thesis, see :mod:`.select`): the most
    #: successes of the run's deriver on ``select_states`` validation initial states (drawn with
    #: ``select_seed``, disjoint from the evaluation states), then the best mean return. Needs
    #: the pipeline to bind the closed-loop check (``bind_closed_loop``)
    select: str = "fitness"
    select_states: int = 100
    select_seed: int = 0
    #: closed_loop: stop restarting as soon as a model's validation success fraction is >= this
    #: (null: always run all ``restarts``)
    restart_until: float | None = None
    value_limit: float | None = 1e8
    range_min: float | None = 1e-5
    range_max: float | None = 1e3
    tournament_size: int = 2
    depth_bias: float = 1.0
    uniform_rate: float = 0.1
    prune_tol: float | None = 0.0
    log_interval_s: float | None = 10.0

    def __post_init__(self) -> None:
        if self.version not in VERSIONS:
            raise ConfigError(f"version = {self.version!r} is invalid; valid versions: {', '.join(VERSIONS)}")
        for name in ("head_functions", "tail_functions"):
            names = [str(n) for n in getattr(self, name)]
            try:
                prims = function_set(names)
            except ValueError as e:
                raise ConfigError(f"{name} = {names}: {e}") from None
            if name == "tail_functions":
                prot = [p.name for p in prims if p.protected]
                if prot:
                    valid = [n for n in available_functions() if not function_set([n])[0].protected]
                    raise ConfigError(f"tail_functions = {names}: {', '.join(prot)} is protected and allowed "
                                      f"only in head_functions; valid tail functions: {', '.join(valid)}")
        if not self.constants:
            raise ConfigError("constants = [] is invalid: the head partition needs at least one constant")
        if not all(math.isfinite(float(c)) for c in self.constants):
            raise ConfigError(f"constants = {list(self.constants)} is invalid: constants must be finite")
        if not (isinstance(self.population_size, int) and self.population_size >= 8):
            raise ConfigError(f"population_size = {self.population_size!r} is invalid: must be an integer >= 8")
        if not (self.head_ratio >= 0 and math.isfinite(self.head_ratio)):
            raise ConfigError(f"head_ratio = {self.head_ratio} is invalid: head:tail ratio must be >= 0")
        if self.max_features < 1:
            raise ConfigError(f"max_features = {self.max_features} is invalid: must be >= 1")
        if self.max_depth < 1:
            raise ConfigError(f"max_depth = {self.max_depth} is invalid: must be >= 1")
        if self.generations is not None and self.generations < 1:
            raise ConfigError(f"generations = {self.generations} is invalid: must be >= 1 (or null with "
                              f"a time_budget_s)")
        if self.generations is None and self.time_budget_s is None:
            raise ConfigError("generations = null needs a time_budget_s: the run would never stop")
        if self.version == "v3" and self.generations is None:
            raise ConfigError("generations = null is invalid for version v3: Algorithm 8 needs G_max")
        if self.epochs < 1:
            raise ConfigError(f"epochs = {self.epochs} is invalid: must be >= 1")
        if self.threads < 1:
            raise ConfigError(f"threads = {self.threads} is invalid: must be >= 1")
        if self.workers < 1:
            raise ConfigError(f"workers = {self.workers} is invalid: must be >= 1")
        if self.time_budget_s is not None and not self.time_budget_s > 0:
            raise ConfigError(f"time_budget_s = {self.time_budget_s} is invalid: must be > 0 or null")
        for name in ("coef_bound", "value_limit", "range_max"):
            v = getattr(self, name)
            if v is not None and not v > 0:
                raise ConfigError(f"{name} = {v} is invalid: must be > 0 or null")
        if self.smooth_jitter is not None and not (0 < self.smooth_jitter < 1):
            raise ConfigError(f"smooth_jitter = {self.smooth_jitter} is invalid: must be in (0, 1) (a fraction "
                              f"of the data's extent per dimension) or null")
        if not (0 < self.smooth_tol < math.inf):
            raise ConfigError(f"smooth_tol = {self.smooth_tol} is invalid: must be > 0 (a fraction of a "
                              f"feature's range)")
        if self.input_scale is not None and self.input_scale not in INPUT_SCALES:
            raise ConfigError(f"input_scale = {self.input_scale!r} is invalid; valid: {', '.join(INPUT_SCALES)} "
                              f"or null")
        if not (isinstance(self.restarts, int) and self.restarts >= 1):
            raise ConfigError(f"restarts = {self.restarts!r} is invalid: must be an integer >= 1")
        if self.select not in SELECTS:
            raise ConfigError(f"select = {self.select!r} is invalid; valid: {', '.join(SELECTS)}")
        if self.select_states < 1:
            raise ConfigError(f"select_states = {self.select_states} is invalid: must be >= 1")
        if self.restart_until is not None:
            if self.select != "closed_loop":
                raise ConfigError(f"restart_until = {self.restart_until} needs select = closed_loop (it is a "
                                  f"validation success fraction); got select = {self.select!r}")
            if not 0 < self.restart_until <= 1:
                raise ConfigError(f"restart_until = {self.restart_until} is invalid: must be in (0, 1] (a "
                                  f"success fraction) or null")
        if self.smooth_jitter is not None and self.version == "v1":
            raise ConfigError("smooth_jitter is a v2/v3 feature test; version v1 has no feature rule")
        if self.independence_tol is not None and not 0 <= self.independence_tol < 1:
            raise ConfigError(f"independence_tol = {self.independence_tol} is invalid: must be in [0, 1) or null")
        if self.range_min is not None and not self.range_min >= 0:
            raise ConfigError(f"range_min = {self.range_min} is invalid: must be >= 0 or null")
        if self.range_min is not None and self.range_max is not None and self.range_min > self.range_max:
            raise ConfigError(f"range_min = {self.range_min} > range_max = {self.range_max}")
        if self.tournament_size < 1:
            raise ConfigError(f"tournament_size = {self.tournament_size} is invalid: must be >= 1")
        if not self.depth_bias >= 0:
            raise ConfigError(f"depth_bias = {self.depth_bias} is invalid: must be >= 0")
        if not 0.0 <= self.uniform_rate <= 1.0:
            raise ConfigError(f"uniform_rate = {self.uniform_rate} is invalid: must be in [0, 1]")
        if self.prune_tol is not None and not self.prune_tol >= 0:
            raise ConfigError(f"prune_tol = {self.prune_tol} is invalid: must be >= 0 or null")
        if self.log_interval_s is not None and not self.log_interval_s > 0:
            raise ConfigError(f"log_interval_s = {self.log_interval_s} is invalid: must be > 0 or null")

    # --- derived --------------------------------------------------------------------------------
    def layout(self, n_vars: int) -> dict[str, Any]:
        n_term = n_vars + len(self.constants)
        n_func = self.population_size - n_term
        if n_func < 2:
            raise ValueError(f"population_size = {self.population_size} is too small for {n_vars} variables "
                             f"and {len(self.constants)} constants: need at least {n_term + 2} nodes")
        n_head = int(round(n_func * self.head_ratio / (1.0 + self.head_ratio)))
        n_head = min(max(n_head, 0), n_func - 1)
        return {"n_vars": n_vars, "constants": [float(c) for c in self.constants], "n_head": n_head,
                "n_tail": n_func - n_head, "head_functions": [str(f) for f in self.head_functions],
                "tail_functions": [str(f) for f in self.tail_functions], "max_depth": int(self.max_depth)}

    def settings(self) -> Settings:
        return Settings(version=self.version, max_features=int(self.max_features),
                        value_limit=self.value_limit, range_min=self.range_min, range_max=self.range_max,
                        coef_bound=self.coef_bound, independence_tol=self.independence_tol,
                        smooth_tol=self.smooth_tol if self.smooth_jitter is not None else None,
                        tournament_size=int(self.tournament_size),
                        depth_bias=float(self.depth_bias), uniform_rate=float(self.uniform_rate),
                        log_interval_s=self.log_interval_s)


def stack_point_sets(data, fitter) -> tuple[np.ndarray, dict[str, slice]]:
    """One (N_total, n) matrix of every point set the fitter reads, and each set's row slice."""
    names = [n for n in getattr(fitter, "needs", ("current",)) if n in data.point_sets]
    if not names:
        names = ["current"] if "current" in data.point_sets else sorted(data.point_sets)[:1]
    if not names:
        raise ValueError("the data set has no point sets to evaluate features on")
    mats, slices, start = [], {}, 0
    for n in names:
        m = np.asarray(data.point_sets[n], dtype=np.float64)
        if m.ndim != 2:
            raise ValueError(f"point set {n!r} has shape {m.shape}; expected (N, n)")
        mats.append(m)
        slices[n] = slice(start, start + m.shape[0])
        start += m.shape[0]
    widths = {m.shape[1] for m in mats}
    if len(widths) != 1:
        raise ValueError(f"point sets {names} have different state dimensions {sorted(widths)}")
    return np.concatenate(mats, axis=0), slices


def jitter_points(X: np.ndarray, fraction: float, seed: int) -> np.ndarray:
    """X moved by u * fraction * extent per dimension, u uniform in [-1, 1] (seeded), where the
    extent is max - min of X in that dimension.

    The smoothness test compares every feature on X and on these points: a feature that changes by
    a large part of its range within a small fraction of the sampled box varies on a scale the
    samples do not resolve. SNGP builds such features from huge head constants (a logistic3 /
    BentGeneral with a 1e4-1e7 slope is a step function, e.g. one that takes a third value exactly
    on the grid line alpha = 0 of a grid data set); they fit the samples and make the V between
    them arbitrary."""
    rng = np.random.default_rng([int(seed) % (1 << 32), 0x5EED])
    ext = np.ptp(X, axis=0)
    return X + rng.uniform(-1.0, 1.0, size=X.shape) * (fraction * ext)


def input_scaling(Xc: np.ndarray, warm_start: Any = None) -> tuple[np.ndarray, np.ndarray]:
    """(center, inv_scale) of ``input_scale = "extent"``: z = (x - center) * inv_scale maps the
    training states' min..max onto -1..1 per variable (a constant variable: center 0, scale 1).
    A warm start that was evolved on scaled variables keeps its own scaling (its nodes mean
    functions of those z)."""
    if isinstance(warm_start, dict) and "input_center" in warm_start:
        return (np.asarray(warm_start["input_center"], dtype=np.float64),
                np.asarray(warm_start["input_inv_scale"], dtype=np.float64))
    lo, hi = Xc.min(axis=0), Xc.max(axis=0)
    half = (hi - lo) / 2.0
    ok = half > 0
    center = np.where(ok, (hi + lo) / 2.0, 0.0)
    return center, np.where(ok, 1.0 / np.where(ok, half, 1.0), 1.0)


def prune_model(eng: Engine, tol: float) -> tuple[list[int], np.ndarray | None, float]:
    """Greedy backward elimination of features (see the module docstring)."""
    feats, coef, f_best = list(eng.features), eng.coef, eng.fitness
    if not feats or coef is None or not math.isfinite(f_best):
        return feats, coef, f_best
    f_null, _ = eng._call([], None)
    if math.isfinite(f_null) and f_null > f_best:
        allowed = f_best + tol * (f_null - f_best)
    else:
        allowed = f_best + tol * abs(f_best)
    cur, cur_coef, cur_f = feats, coef, f_best
    # features with a zero coefficient go first (free), then greedy elimination
    nz = [j for j, b in zip(cur, cur_coef[1:]) if b != 0.0]
    if len(nz) < len(cur):
        f, c = eng._call(nz, None)
        if f <= allowed:
            cur, cur_coef, cur_f = nz, c, f
    while cur:
        trial_best = None
        for k in range(len(cur)):
            trial = cur[:k] + cur[k + 1:]
            f, c = eng._call(trial, None)
            if f <= allowed and (trial_best is None or f < trial_best[0]):
                trial_best = (f, c, trial)
        if trial_best is None:
            break
        cur_f, cur_coef, cur = trial_best
    return cur, cur_coef, cur_f


@register("regressor", "sngp", config=SNGPConfig)
class SNGPRegressor(Regressor):
    """SNGP symbolic regression: ``fit(data, fitter, seed, warm_start=None)``."""

    #: the models it returns (esrl.models.symbolic.SymbolicV), checked against the deriver early
    model_capabilities = frozenset({"value", "grad", "symbolic"})

    def __init__(self, config: SNGPConfig | None = None):
        self.config = config if config is not None else SNGPConfig()

    def fit(self, data, fitter, seed: int, warm_start: Any = None, variable_names=None) -> RegressionResult:
        """Evolve a model of ``data`` with ``fitter``; ``warm_start`` = a previous result's
        ``state`` (same layout and data dimension) continues from that population."""
        with single_blas_thread():
            return self._fit(data, fitter, seed, warm_start, variable_names)

    @property
    def selects_closed_loop(self) -> bool:
        """True when the kept model depends on the closed-loop check (the run's deriver and
        success test), so that the pipeline's model cache keys the fit by them too."""
        return self.config.select == "closed_loop"

    def bind_closed_loop(self, env, deriver, n_steps: int, window: int, band: float,
                         eval_states=None, actions=None, fallback_model=None) -> None:
        """Called by the pipeline before ``fit``: what ``select = closed_loop`` simulates (the env,
        the run's deriver, the episode length and the success test of the evaluation). The
        evaluation states are passed only to refuse a validation set that shares one of them.
        ``actions`` and ``fallback_model`` (the learned numeric V) are given to each candidate as
        the pipeline gives them to the kept model, so the check simulates what the evaluation will."""
        if self.config.select != "closed_loop":
            self._check = None
            return
        from esrl.regressors.sngp.select import make_check

        self._check = make_check(env, deriver, n_steps, window, band, self.config.select_states,
                                 self.config.select_seed, eval_states=eval_states, actions=actions,
                                 fallback_model=fallback_model)

    def _fit(self, data, fitter, seed, warm_start, variable_names) -> RegressionResult:
        cfg = self.config
        t0 = time.time()
        hits0 = start_fit()
        check = getattr(self, "_check", None)
        if cfg.select == "closed_loop" and check is None:
            raise ConfigError("regressor.select = closed_loop needs the closed-loop check of the pipeline "
                              "(SNGPRegressor.bind_closed_loop before fit); use select = fitness otherwise")
        fitter.bind(data)
        X, slices = stack_point_sets(data, fitter)
        center = inv_scale = None
        if cfg.input_scale is not None:
            center, inv_scale = input_scaling(X[slices.get("current", next(iter(slices.values())))], warm_start)
            X = scaled_inputs(X, center, inv_scale)
        if cfg.smooth_jitter is not None:  # (v2/v3 only: the config refuses it with v1)
            cur = slices.get("current", next(iter(slices.values())))
            J = jitter_points(X[cur], cfg.smooth_jitter, seed)
            slices[JITTER] = slice(X.shape[0], X.shape[0] + J.shape[0])
            X = np.concatenate([X, J], axis=0)
        layout = cfg.layout(X.shape[1])
        if warm_start is not None:
            warm_start = _check_warm(warm_start, layout)
        settings = cfg.settings()
        names = list(variable_names) if variable_names is not None else None
        runs, scores = [], []
        for r in range(cfg.restarts):
            run = self._one_run(X, slices, fitter, settings, layout, restart_seed(seed, r), names, warm_start,
                                center, inv_scale)
            runs.append(run)
            if check is not None:
                sc = check(run["model"])
                scores.append(sc)
                log.info("sngp restart %d/%d: fitness %.6g, closed-loop validation success %.1f %%, mean "
                         "return %.4g", r + 1, cfg.restarts, run["fitness"], 100 * sc["success"],
                         sc["mean_return"])
                if cfg.restart_until is not None and sc["success"] >= cfg.restart_until:
                    break
            elif cfg.restarts > 1:
                log.info("sngp restart %d/%d: fitness %.6g", r + 1, cfg.restarts, run["fitness"])
            if run["info"].get("stop") == "interrupted":
                break
        k = select_run(runs, scores, cfg.select)
        best = runs[k]
        info = best["info"]
        if cfg.restarts > 1:
            info["restarts"] = [
                {"fitness": rr["fitness"], **({"validation": scores[i]} if scores else {})}
                for i, rr in enumerate(runs)]
            info["selected_restart"] = k
            info["restarts_run"] = len(runs)
            # the same as one string (metrics.json keeps scalar entries only): fitness[/success]
            info["restart_summary"] = "; ".join(
                f"{rr['fitness']:.6g}" + (f"/{scores[i]['success']:.3f}" if scores else "")
                for i, rr in enumerate(runs))
            for key in ("generations", "evaluations", "fit_calls", "accepted"):
                info[key + "_all_restarts"] = int(sum(rr["info"].get(key, 0) for rr in runs))
            if any(rr["info"].get("stop") == "interrupted" for rr in runs):
                info["stop"] = "interrupted"
        if scores:
            info["validation"] = scores[k]
            info["validation_success"] = scores[k]["success"]
            info["validation_mean_return"] = scores[k]["mean_return"]
        info["runtime_s"] = time.time() - t0
        # LP solves stopped by the wall clock (0 = the fit did not depend on machine speed)
        info["time_limited_solves"] = time_limit_hits(hits0)
        log.info("sngp done: fitness %.6g, %d features, complexity %d, %d generations in %.1f s%s",
                 best["fitness"], info["features"], info["complexity"], info["generations"], info["runtime_s"],
                 f" (restart {k + 1} of {len(runs)})" if len(runs) > 1 else "")
        return RegressionResult(model=best["model"], fitness=float(best["fitness"]), pareto=best["pareto"],
                                info=info, state=best["state"])

    def _one_run(self, X, slices, fitter, settings, layout, seed, names, warm_start, center, inv_scale):
        """One SNGP run (the schedule of ``version``) and its finished model."""
        cfg = self.config
        t0 = time.time()
        ctx = Context(X, slices, fitter, settings, layout, int(seed), names)
        best, info, archive = run_schedule(ctx, cfg.version, cfg.generations, cfg.threads, cfg.epochs,
                                           cfg.workers, cfg.time_budget_s, cfg.target_fitness, warm_start)
        # rebuild the best population here, refit, prune, make the model (LP fitters: with the
        # fallback solvers, so that a numerically unlucky cold solve does not lose the model)
        with robust_solves():
            pop = Population.from_state(best.state, X)
            eng = Engine(pop, fitter, slices, settings, thread_rng(seed, 1 << 30, 0), ctx.variable_names,
                         features_hint=best.state.get("features"))
            info["evolved_fitness"] = eng.fitness
            if not math.isfinite(eng.fitness) and math.isfinite(best.fitness):
                log.warning("sngp: the refit of the best population failed (fitness %s, evolved %.6g); the "
                            "model is the intercept only", eng.fitness, best.fitness)
            feats, coef, fit = eng.features, eng.coef, eng.fitness
            if cfg.prune_tol is not None and cfg.version != "v1":
                feats, coef, fit = prune_model(eng, cfg.prune_tol)
        if coef is None:
            coef = np.zeros(len(feats) + 1)
        coef = np.array(coef, dtype=np.float64)
        if cfg.prune_tol is not None and feats and coef[0] != 0.0:
            scale = float(np.max(np.abs(pop.values(feats)[:, slices.get("current", next(iter(slices.values())))].T
                                        @ coef[1:]))) if len(feats) else 0.0
            if abs(coef[0]) <= 1e-9 * scale:
                coef[0] = 0.0
        d = model_dict(pop, feats, coef, fit, ctx.variable_names)
        archive.add(d["complexity"], fit, d)
        state = best.state
        if center is not None:  # back to the raw variables (the archive keeps its complexities)
            d = unscale_inputs(d, center, inv_scale)
            for e in archive.entries:
                if isinstance(e.get("model"), dict) and "nodes" in e["model"]:
                    e["model"] = unscale_inputs(e["model"], center, inv_scale)
            state = dict(state, input_center=[float(c) for c in center],
                         input_inv_scale=[float(v) for v in inv_scale])
        info.update({"version": cfg.version, "features": len(d["outputs"]), "model": d,
                     "complexity": d["complexity"], "fitness": fit,
                     "population_size": pop.L, "n_head": pop.n_head, "n_tail": pop.n_tail})
        info["runtime_s"] = time.time() - t0
        return {"model": build_model(d), "fitness": float(fit), "pareto": archive.entries, "info": info,
                "state": state}


def restart_seed(seed: int, r: int) -> int:
    """The seed of restart r: the run's seed for r = 0, else one derived from (seed, r)."""
    if r == 0:
        return int(seed)
    ss = np.random.SeedSequence(entropy=int(seed) % (1 << 64), spawn_key=(RESTART_TAG, int(r)))
    return int(ss.generate_state(1, dtype=np.uint64)[0] >> np.uint64(1))


def select_run(runs: list[dict], scores: list[dict], how: str) -> int:
    """Index of the kept run: the lowest fitness ("fitness"; ties: the earlier run), or the best
    closed-loop score (success, then mean return; ties: the lower fitness, then the earlier run)."""
    if how == "closed_loop" and scores:
        from esrl.regressors.sngp.select import rank_key

        return max(range(len(scores)), key=lambda i: (rank_key(scores[i]), -_finite(runs[i]["fitness"]), -i))
    return min(range(len(runs)), key=lambda i: (_finite(runs[i]["fitness"]), i))


def _finite(f: float) -> float:
    return f if f == f else math.inf


_LAYOUT_KEYS = ("n_vars", "constants", "n_head", "n_tail", "head_functions", "tail_functions", "max_depth")


def _check_warm(state: Any, layout: dict[str, Any]) -> dict[str, Any]:
    if not isinstance(state, dict) or state.get("format") != "esrl.sngp_population/1":
        raise ValueError("warm_start must be the state of a previous SNGP result (RegressionResult.state)")
    for k in _LAYOUT_KEYS:
        a, b = state.get(k), layout[k]
        if (list(a) if isinstance(a, (list, tuple)) else a) != (list(b) if isinstance(b, (list, tuple)) else b):
            raise ValueError(f"warm_start population has {k} = {a!r} but this configuration gives {b!r}")
    return state


__all__ = ["SNGPConfig", "SNGPRegressor", "complexity"]
