"""Algorithm 6 as a learner: approximate V-iteration and approximate policy iteration (section 4.2).

``learner=approx_vi`` and ``learner=approx_pi`` run the generalised skeleton of thesis
Algorithm 6 with any registered regressor and fitter inside every iteration, on a fixed set of
sample states X^D (a grid or a quasi-random set over the env's state box) and a discrete action
set U^D (same convention as ``learner=fuzzy_vi``'s ``actions``)::

    V_0 = 0
    pi_0(x) = argmax_u rho(x, u, f(x, u))                              for x in X^D
    repeat  k = 0, 1, ...
        V^D_{k+1}(x) = rho(x, pi_k(x), x*) + gamma V_k(x*),  x* = f(x, pi_k(x))
        approx_vi:  fit V_{k+1} to  M = A(x),                  T = V^D_{k+1}(x)    ("value" form)
        approx_pi:  fit V_{k+1} to  M = A(x) - gamma A(x*),    T = rho(x, pi_k(x), x*)  ("bellman")
        pi_{k+1}(x) = argmax_u rho(x, u, f(x, u)) + gamma V_{k+1}(f(x, u))
    until max_{x in X^D} |V_{k+1}(x) - V_k(x)| < epsilon   (or max_iterations)

Because pi_k is greedy for V_k, V^D_{k+1} is the Bellman backup max_u [rho + gamma V_k(f(x, u))]
(the V-iteration target); the policy-iteration form fits the Bellman equation of the fixed
policy pi_k, i.e. a (least-squares, ModeA/AB/ABC-weighted, ...) policy evaluation (4.4)-(4.6).

How the form maps onto fitters (section 4.4): a fitter reading the array ``target`` is a
value-form fitter (``mse`` with ``target: value``); a fitter reading the point set ``next`` and
the array ``reward`` is a Bellman-form fitter (``mse`` with ``target: bellman``, ``modea``,
``modeab``, ``modeabc``). ``approx_vi`` accepts only the first kind and ``approx_pi`` only the
second (the thesis defines ModeA/B/C for the policy-iteration form only and leaves V-iteration
approximators to future work, 4.3.5); for ``fitter: mse`` without an explicit ``target`` the
learner sets it to the form of the algorithm. The check happens at config time, as does the
validation of the regressor's and fitter's config overrides (``regressor_config``,
``fitter_config``; the same convention as ``fitter=horizon``'s ``base_config``).

Per iteration the regressor gets a :class:`~esrl.fitters.base.FitData` with the point sets
``current`` (X^D), ``next`` (x* under pi_k), ``goal`` (x_des) and ``support`` (condition-B
support points: X^D, or ``n_support`` quasi-random points), and the arrays ``target``,
``reward``, ``best_action``, ``state_low``, ``state_high``, ``wrap_mask`` and ``actions``. All
N*M transitions f(x, u), rho(x, u, f(x, u)) are computed once (X^D is fixed); an iteration then
costs one evaluation of the current V on the N*M next states plus one regression.

Warm start: a regressor's ``RegressionResult.state`` (for SNGP the final population, see
``esrl.regressors.sngp.plugin.SNGPRegressor.fit``) is passed back as ``warm_start`` to the next
iteration's fit (``warm_start: true``, default), so SNGP continues evolving from the previous
iteration's population re-evaluated on the new data; ``fuzzy_bf`` ignores it. Each iteration's
regressor seed is derived from (seed, iteration).

Convergence: the thesis' "until convergence criterion is not satisfied" is read as the
sup-norm change of V on the sample states, max |V_{k+1} - V_k| < epsilon, the rule of fuzzy
V-iteration (1.7) on the samples. (A stochastic regressor such as SNGP rarely meets it; then
``max_iterations`` stops the loop and ``info["converged"]`` is false.)

With ``regressor: fuzzy_bf`` on the grid whose nodes are the sample states (the same
``counts`` for both), the value-form least-squares fit interpolates the targets exactly, so
approx_vi is fuzzy V-iteration (1.6) step by step; the Bellman-form fit solves
(I - gamma P_pi) theta = r_pi exactly, so approx_pi is Howard's policy iteration on the fuzzy
operator. Both then reach the fixed point of ``learner=fuzzy_vi`` (tests).

Returned model: the last fitted V (a SymbolicV for SNGP, a FuzzyBFV for fuzzy_bf) with
``actions = U``, so ``deriver=baseline`` maximises over the same U and ``deriver=qspd`` gets a
symbolic V with a gradient. ``info``: ``iterations``, ``converged``, ``stop``, per-iteration
lists ``change``, ``fitness``, ``policy_changes`` and ``iteration_s``, and their final values.
A fit with a non-finite fitness (no usable model, e.g. every SNGP candidate infeasible) is not
accepted: V_k and the warm-start state are kept, the iteration counts (``failed_fits``) and its
change is NaN; three such fits in a row stop the loop (``stop = "fit_failed"``).
"""
from __future__ import annotations

import logging
import math
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from esrl.derivers import bellman
from esrl.fitters.base import FitData
from esrl.learners.base import Learner, LearnResult
from esrl.learners.dataset import SAMPLERS, sample_states
from esrl.models.fuzzy import check_grid_counts
from esrl.registry import ConfigError, build_config, get, register

log = logging.getLogger(__name__)

#: point sets and arrays this learner puts into every iteration's FitData
POINT_SETS = ("current", "next", "goal", "support")
ARRAYS = ("target", "reward", "best_action", "state_low", "state_high", "wrap_mask", "actions")
FORMS = {"value": "approx_vi", "bellman": "approx_pi"}
#: stop after this many consecutive fits without a usable model (a deterministic regressor
#: would only repeat the same failure)
MAX_FAILED_IN_A_ROW = 3


def fitter_form(fitter) -> str | None:
    """"value" (reads ``target``), "bellman" (reads ``next`` and ``reward``) or None."""
    needs, arrays = tuple(fitter.needs), tuple(fitter.needs_arrays)
    if "target" in arrays and "reward" not in arrays:
        return "value"
    if "reward" in arrays and "next" in needs and "target" not in arrays:
        return "bellman"
    return None


@dataclass
class ApproxConfig:
    """Shared config of approx_vi / approx_pi. Defaults: the chapter-4 pendulum (Table 4.1)."""

    #: the regressor fitted in every iteration (any registered regressor) and its config overrides
    regressor: str = "fuzzy_bf"
    regressor_config: dict[str, Any] = field(default_factory=dict)
    #: the fitter used in every iteration and its config overrides; for ``mse`` without a
    #: ``target`` override the learner sets target = value (approx_vi) / bellman (approx_pi)
    fitter: str = "mse"
    fitter_config: dict[str, Any] = field(default_factory=dict)
    #: sample states X^D: "grid" (``counts`` points per state dimension, both ends included) or
    #: "sobol" / "halton" / "uniform" (``n_states`` points, seed ``sample_seed``)
    states: str = "grid"
    counts: list[int] = field(default_factory=lambda: [31, 31])
    n_states: int = 1000
    #: condition-B support points (point set ``support``): "current" (X^D) or a sampler
    support: str = "current"
    n_support: int = 500
    sample_seed: int = 0
    #: discrete values per action dimension; U is their Cartesian product (as learner=fuzzy_vi)
    actions: list[Any] = field(default_factory=lambda: [[-2.0, -1.6, -1.2, -0.8, -0.4, 0.0, 0.4, 0.8,
                                                         1.2, 1.6, 2.0]])
    gamma: float = 0.95
    #: stop when max over X^D of |V_{k+1} - V_k| < epsilon
    epsilon: float = 1e-4
    max_iterations: int = 50
    #: pass the previous iteration's regressor state (SNGP population) to the next fit
    warm_start: bool = True
    #: bound on (state, action) pairs per env.step call
    max_pairs: int = bellman.DEFAULT_MAX_PAIRS
    #: seconds between INFO progress lines (0: one line per iteration; the others go to DEBUG)
    log_interval_s: float = 0.0

    #: the Algorithm 6 form of this learner (class attribute, not a config field)
    FORM = "value"

    def __post_init__(self) -> None:
        who = FORMS[self.FORM]
        if not (0.0 <= self.gamma < 1.0):
            raise ConfigError(f"gamma = {self.gamma} is invalid: {who} needs 0 <= gamma < 1")
        if not (self.epsilon > 0.0):
            raise ConfigError(f"epsilon = {self.epsilon} is invalid: must be > 0")
        if self.max_iterations < 1:
            raise ConfigError(f"max_iterations = {self.max_iterations} is invalid: must be >= 1")
        if self.max_pairs < 1:
            raise ConfigError(f"max_pairs = {self.max_pairs} is invalid: must be >= 1")
        if not self.log_interval_s >= 0:
            raise ConfigError(f"log_interval_s = {self.log_interval_s} is invalid: must be >= 0")
        if self.states not in SAMPLERS:
            raise ConfigError(f"states = {self.states!r} is invalid; valid: {', '.join(SAMPLERS)}")
        if self.support not in ("current",) + SAMPLERS[1:]:
            raise ConfigError(f"support = {self.support!r} is invalid; valid: current, "
                              f"{', '.join(SAMPLERS[1:])}")
        self.counts = check_grid_counts(self.counts) if self.states == "grid" else [int(c) for c in self.counts]
        if self.n_states < 1:
            raise ConfigError(f"n_states = {self.n_states} is invalid: must be >= 1")
        if self.n_support < 1:
            raise ConfigError(f"n_support = {self.n_support} is invalid: must be >= 1")
        self.actions = bellman.parse_action_values(self.actions, "actions")
        # regressor and fitter: names and overrides validated now, before any work
        get("regressor", self.regressor)  # ConfigError naming the unknown name and the valid ones
        self.regressor_config = dict(self.regressor_config)
        build_config("regressor", self.regressor, self.regressor_config)
        entry = get("fitter", self.fitter)
        self.fitter_config = dict(self.fitter_config)
        if self.fitter == "mse" and "target" not in self.fitter_config:
            self.fitter_config["target"] = self.FORM
        fitter = entry.cls(build_config("fitter", self.fitter, self.fitter_config))
        form = fitter_form(fitter)
        if form != self.FORM:
            detail = f" with target = {self.fitter_config['target']!r}" if self.fitter == "mse" else ""
            other = f"; use learner={FORMS[form]}" if form is not None else ""
            need = ("the array 'target' (V-iteration form: mse with target=value)" if self.FORM == "value" else
                    "the point set 'next' and the array 'reward' (policy-iteration form: mse with "
                    "target=bellman, modea, modeab, modeabc)")
            raise ConfigError(f"fitter = {self.fitter!r}{detail} is invalid: {who} needs a fitter that "
                              f"reads {need}{other}")
        missing = [n for n in fitter.needs if n not in POINT_SETS] + \
                  [n for n in fitter.needs_arrays if n not in ARRAYS]
        if missing:
            raise ConfigError(f"fitter = {self.fitter!r} is invalid: it needs {', '.join(missing)}, which "
                              f"{who} does not provide (it provides {', '.join(POINT_SETS + ARRAYS)})")


@dataclass
class ApproxVIConfig(ApproxConfig):
    FORM = "value"


@dataclass
class ApproxPIConfig(ApproxConfig):
    FORM = "bellman"


def _capabilities(regressor_name: str) -> frozenset:
    """Capabilities of the V models the regressor returns (checked against the deriver early)."""
    if regressor_name == "sngp":
        from esrl.models.symbolic import SymbolicV

        return frozenset(SymbolicV.capabilities)
    if regressor_name == "fuzzy_bf":
        from esrl.regressors.fuzzy_bf import FuzzyBFV

        return frozenset(FuzzyBFV.capabilities)
    cls = get("regressor", regressor_name).cls
    return frozenset(getattr(cls, "model_capabilities", ("value",)))


def iteration_seed(seed: int, k: int) -> int:
    """The regressor seed of iteration k: a function of (seed, k) only."""
    ss = np.random.SeedSequence(entropy=int(seed) % (1 << 64), spawn_key=(int(k),))
    return int(ss.generate_state(1, dtype=np.uint32)[0])


class ApproxLearner(Learner):
    """Algorithm 6 with a regressor + fitter in the loop (see the module docstring)."""

    def __init__(self, config: ApproxConfig):
        self.config = config
        self.form = config.FORM
        self.model = None
        self.model_capabilities = _capabilities(config.regressor)

    @property
    def who(self) -> str:
        return f"learner={self.plugin_name}"

    # --- setup ----------------------------------------------------------------------------------
    def check_env(self, env) -> None:
        """ConfigError now (before any computation) if counts, actions or the regressor grid do
        not fit the env."""
        self.action_set(env)
        self._check_counts(self.config.counts, env, "counts", self.config.states == "grid")
        rc = self.config.regressor_config
        if self.config.regressor == "fuzzy_bf":
            counts = build_config("regressor", "fuzzy_bf", rc).counts
            self._check_counts(counts, env, "regressor_config.counts", True)

    def _check_counts(self, counts, env, what: str, active: bool) -> None:
        if active and len(counts) != env.n_states:
            names = getattr(env, "state_names", ())
            raise ConfigError(f"{self.who}: {what} = {list(counts)} has {len(counts)} entries but the env has "
                              f"{env.n_states} state dimensions {tuple(names)}; give one count per state "
                              f"dimension")

    def action_set(self, env) -> np.ndarray:
        values = bellman.broadcast_per_dim(self.config.actions, env.n_actions, f"{self.who}: actions")
        U = bellman.action_product(values)
        bellman.check_actions_in_box(U, env, self.who)
        return U

    def sample_states(self, env) -> tuple[np.ndarray, np.ndarray]:
        """(X^D, condition-B support points)."""
        cfg = self.config
        self._check_counts(cfg.counts, env, "counts", cfg.states == "grid")
        X = sample_states(env, cfg.states, cfg.n_states, cfg.counts, cfg.sample_seed)
        S = X if cfg.support == "current" else sample_states(env, cfg.support, cfg.n_support, cfg.counts,
                                                             cfg.sample_seed + 1)
        return X, S

    def make_regressor(self):
        cfg = self.config
        return get("regressor", cfg.regressor).cls(build_config("regressor", cfg.regressor, cfg.regressor_config))

    def make_fitter(self):
        """A fresh fitter (a fitter keeps per-data state after bind); its config is built once."""
        cfg = self.config
        if getattr(self, "_fitter_config", None) is None:
            self._fitter_config = build_config("fitter", cfg.fitter, cfg.fitter_config)
        return get("fitter", cfg.fitter).cls(self._fitter_config)

    # --- learning -------------------------------------------------------------------------------
    def learn(self, env, seed: int = 0) -> LearnResult:
        """Run Algorithm 6; BLAS uses one thread meanwhile (many small solves, see
        esrl.regressors.sngp.blas)."""
        from esrl.regressors.sngp.blas import single_blas_thread

        with single_blas_thread():
            return self._learn(env, seed)

    def _learn(self, env, seed: int) -> LearnResult:
        cfg = self.config
        t0 = time.perf_counter()
        U = self.action_set(env)
        X, S = self.sample_states(env)
        N, M = X.shape[0], U.shape[0]
        xn_all, r_all = bellman.transitions(env, X, U, cfg.max_pairs)  # state-major (N*M, n), (N*M,)
        if not np.all(np.isfinite(r_all)):
            i = int(np.nonzero(~np.isfinite(r_all))[0][0])
            raise ValueError(f"non-finite reward {r_all[i]} at state {X[i // M].tolist()}, "
                             f"action {U[i % M].tolist()}")
        goal = np.asarray(env.goal, dtype=np.float64).reshape(1, -1)
        fixed_arrays = {"state_low": np.asarray(env.state_low, dtype=np.float64),
                        "state_high": np.asarray(env.state_high, dtype=np.float64),
                        "wrap_mask": np.asarray(env.wrap_mask, dtype=bool), "actions": U}
        regressor = self.make_regressor()
        t_setup = time.perf_counter() - t0
        log.info("%s: N=%d samples x M=%d actions, gamma=%g, epsilon=%g, regressor=%s, fitter=%s "
                 "(setup %.3f s)", self.plugin_name, N, M, cfg.gamma, cfg.epsilon, cfg.regressor, cfg.fitter,
                 t_setup)

        rows_n = np.arange(N)
        v_prev = np.zeros(N)          # V_0 = 0 on X^D
        v_next_all = np.zeros(N * M)  # V_0 on f(x, u) for every pair
        policy_prev = None
        model, state = None, None
        hist: dict[str, list] = {"change": [], "fitness": [], "policy_changes": [], "iteration_s": []}
        converged, stop = False, "max_iterations"
        last_log = -math.inf
        k = n_failed = n_failed_row = 0
        while k < cfg.max_iterations:
            t_it = time.perf_counter()
            # greedy policy pi_k on V_k and the targets V^D_{k+1}
            G = (r_all + cfg.gamma * v_next_all).reshape(N, M)
            G = np.where(np.isnan(G), -np.inf, G)
            policy = np.argmax(G, axis=1)
            pairs = rows_n * M + policy
            data = FitData(
                point_sets={"current": X, "next": xn_all[pairs], "goal": goal, "support": S},
                arrays={"target": G[rows_n, policy], "reward": r_all[pairs], "best_action": policy,
                        **fixed_arrays},
                gamma=float(cfg.gamma))
            fitter = self.make_fitter()
            warm = state if cfg.warm_start else None
            try:
                res = regressor.fit(data, fitter, iteration_seed(seed, k + 1), warm_start=warm)
            except ValueError as e:  # e.g. fuzzy_bf: the fitter returned no usable coefficients
                if model is None:
                    raise
                log.warning("%s: iteration %d: the fit failed (%s); stopping with the previous V",
                            self.plugin_name, k + 1, e)
                stop = "fit_failed"
                break
            if res.info.get("stop") == "interrupted":  # Ctrl-C in the SNGP evolution: stop learning
                err = KeyboardInterrupt(f"{self.plugin_name}: interrupted in iteration {k + 1}")
                if model is not None:  # V_k of the last complete iteration: the pipeline saves it
                    model.actions = U
                    err.model = model
                raise err
            k += 1
            if not math.isfinite(float(res.fitness)):
                # no usable model this time (e.g. every SNGP candidate infeasible, or LP time
                # limits): keep V_k and the previous warm-start state; the next iteration uses a
                # different regressor seed
                n_failed += 1
                for key, v in (("change", math.nan), ("fitness", math.inf), ("policy_changes", 0),
                               ("iteration_s", time.perf_counter() - t_it)):
                    hist[key].append(v)
                log.warning("%s: iteration %d: the fit has fitness %s (%s); keeping the previous V",
                            self.plugin_name, k, res.fitness, res.info.get("reason", "no usable model"))
                n_failed_row += 1
                if n_failed_row >= MAX_FAILED_IN_A_ROW:
                    stop = "fit_failed"
                    break
                continue
            n_failed_row = 0
            state = res.state
            model = res.model
            v_new = np.asarray(model.value(X), dtype=np.float64).reshape(-1)
            diff = np.abs(v_new - v_prev)
            change = float(np.max(diff)) if np.all(np.isfinite(diff)) else math.inf
            n_changed = N if policy_prev is None else int(np.count_nonzero(policy != policy_prev))
            v_next_all = np.asarray(model.value(xn_all), dtype=np.float64).reshape(-1)
            v_prev, policy_prev = v_new, policy
            dt = time.perf_counter() - t_it
            hist["change"].append(change)
            hist["fitness"].append(float(res.fitness))
            hist["policy_changes"].append(n_changed)
            hist["iteration_s"].append(dt)
            now = time.perf_counter()
            level = logging.INFO if now - last_log >= cfg.log_interval_s else logging.DEBUG
            if level == logging.INFO:
                last_log = now
            log.log(level, "%s: iteration %d, change %.4g, fitness %.6g, %d policy changes, %.2f s (total %.1f s)",
                    self.plugin_name, k, change, float(res.fitness), n_changed, dt, now - t0)
            if change < cfg.epsilon:
                converged, stop = True, "converged"
                break
        runtime = time.perf_counter() - t0
        if model is None:
            raise ValueError(f"{self.who}: no iteration produced a usable model ({k} fits with non-finite "
                             f"fitness, regressor={cfg.regressor}, fitter={cfg.fitter})")
        info = {"iterations": k, "converged": converged, "stop": stop, "runtime_s": runtime,
                "failed_fits": n_failed,
                "setup_s": t_setup, "n_samples": N, "n_actions": M, "form": self.form,
                "regressor": cfg.regressor, "fitter": cfg.fitter,
                # of the returned model (the last accepted fit)
                "final_change": next((c for c in reversed(hist["change"]) if not math.isnan(c)), math.inf),
                "final_fitness": next((f for f in reversed(hist["fitness"]) if math.isfinite(f)), math.inf),
                **hist}
        if hist["fitness"]:  # the last regression's scalar details (the last accepted or failed fit)
            info["last_regression"] = {kk: v for kk, v in res.info.items()
                                       if isinstance(v, (int, float, str, bool))}
        level = logging.INFO if converged else logging.WARNING
        log.log(level, "%s: %s after %d iterations, change %.3g, fitness %.6g, %.1f s", self.plugin_name,
                "converged" if converged else f"NOT converged ({stop})", k, info["final_change"],
                info["final_fitness"], runtime)
        model.actions = U
        if isinstance(getattr(model, "info", None), dict):
            model.info.update({"learner": self.plugin_name, "iterations": k, "converged": converged,
                               "gamma": float(cfg.gamma)})
        self.model = model
        return LearnResult(model=model, info=info)

    # --- use of the learned V ---------------------------------------------------------------------
    def greedy_transitions(self, env, X: np.ndarray, model=None) -> dict[str, np.ndarray]:
        """Greedy action over U under the learned V for states X (as learner=fuzzy_vi)."""
        model = model if model is not None else self.model
        if model is None:
            raise RuntimeError("greedy_transitions needs a learned model: call learn() first or pass model=")
        U = getattr(model, "actions", None)
        U = self.action_set(env) if U is None else U
        return bellman.greedy_transitions(env, model, X, U, self.config.gamma, self.config.max_pairs)


@register("learner", "approx_vi", config=ApproxVIConfig)
class ApproxVI(ApproxLearner):
    """Approximate V-iteration (Algorithm 6, value form) with a regressor and fitter in the loop."""


@register("learner", "approx_pi", config=ApproxPIConfig)
class ApproxPI(ApproxLearner):
    """Approximate policy iteration (Algorithm 6, Bellman form) with a regressor and fitter in the loop."""
