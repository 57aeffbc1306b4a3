"""One run: env -> learner -> V model -> deriver -> simulation -> metrics, logged to the job dir.

``prepare`` builds and validates every plugin from the composed config before any heavy work;
``run`` then executes the stages, writing each result as soon as it exists, so an interrupted
run keeps what it finished (model file, finished trajectories).
"""
from __future__ import annotations

import logging
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from omegaconf import DictConfig, OmegaConf

from esrl import registry
from esrl.fitters.lp import robust_solves
from esrl.io.stage_lock import stage_lock
from esrl.registry import ConfigError

log = logging.getLogger(__name__)


@dataclass
class Prepared:
    cfg: DictConfig
    env: Any
    learner: Any
    deriver: Any
    regressor: Any
    fitter: Any
    sr_data: Any
    eval: Any
    x0: np.ndarray
    n_steps: int


def _plugin(kind: str, cfg: DictConfig) -> Any:
    node = cfg.get(kind)
    if node is None:
        raise ConfigError(f"no {kind} selected; choose one with {kind}=<name> from: "
                          f"{', '.join(registry.available(kind))}")
    return registry.make_from_config(kind, node)


def prepare(cfg: DictConfig) -> Prepared:
    """Build and cross-check all plugins; raises ConfigError before any computation."""
    registry.load_all_plugins()
    from esrl.schema import EvalConfig

    ev = _structured(EvalConfig, cfg.eval)
    # seeds go to numpy's generators, which refuse negative ones only when the stage starts
    for key in ("seed", "learner_seed", "replicate", "replicates"):
        v = cfg.get(key)
        if v is not None and int(v) < 0:
            raise ConfigError(f"{key} = {v} is invalid: must be an integer >= 0")
    if cfg.get("replicates") and cfg.replicate >= cfg.replicates:
        raise ConfigError(f"replicate = {cfg.replicate} is outside this method's {cfg.replicates} replicate(s) "
                          f"(valid 0..{cfg.replicates - 1}); skipped")
    env = _plugin("env", cfg)
    learner = _plugin("learner", cfg)
    deriver = _plugin("deriver", cfg)
    regressor = _plugin("regressor", cfg) if cfg.get("regressor") is not None else None
    fitter = _plugin("fitter", cfg) if cfg.get("fitter") is not None else None
    if (regressor is None) != (fitter is None):
        raise ConfigError("regressor and fitter go together: choose both (e.g. regressor=sngp fitter=mse) "
                          "or neither")
    produces_v = bool(getattr(learner, "model_capabilities", ("value",)))
    if not produces_v and regressor is None:
        raise ConfigError(f"learner={learner.plugin_name} produces a data set of optimal transitions, not a V "
                          f"model: choose a regressor and a fitter too (e.g. regressor=sngp fitter=horizon)")
    sr_data = None
    if regressor is not None:
        from esrl.learners.dataset import SampleConfig

        sr_data = _structured(SampleConfig, cfg.sr_data)
    if hasattr(learner, "check_env"):
        learner.check_env(env)
    fitted = regressor is not None and deriver.uses_fit
    check_deriver_model(deriver, learner, regressor, fitter)
    if fitted:
        _check_fit_data(learner, fitter, sr_data)
        if hasattr(regressor, "check_env"):
            regressor.check_env(env)
        if hasattr(learner, "fit_data"):  # (trajopt) its own samples: the sampling keys would be ignored
            from esrl.learners.dataset import SampleConfig

            unused = [k for k in ("states", "counts", "n_states", "next_all", "order_tol")
                      if getattr(sr_data, k) != getattr(SampleConfig(), k)]
            if unused:  # a warning, not an error: a combo's sr_data may meet the ch5 learner
                log.warning("sr_data.%s = %s is not used: learner=%s brings its own samples (only "
                            "sr_data.support, n_support and seed apply)", ", sr_data.".join(unused),
                            ", ".join(repr(getattr(sr_data, k)) for k in unused), learner.plugin_name)
        if (sr_data.states == "grid" and not hasattr(learner, "fit_data")
                and len(sr_data.counts) != env.n_states):  # (trajopt brings its own samples)
            raise ConfigError(f"sr_data.counts = {list(sr_data.counts)} has {len(sr_data.counts)} entries; the "
                              f"env has {env.n_states} state dimensions ({', '.join(env.state_names)})")
    if hasattr(deriver, "check_env"):
        deriver.check_env(env)
    n_steps = int(round(ev.t_sim / env.dt))
    if n_steps < ev.success_steps:
        raise ConfigError(f"eval.t_sim = {ev.t_sim} gives {n_steps} steps of dt = {env.dt}; "
                          f"need at least eval.success_steps = {ev.success_steps}")
    if ev.success_dims is not None:
        bad = [d for d in ev.success_dims if d >= env.n_states]
        if bad:
            raise ConfigError(f"eval.success_dims = {ev.success_dims} is invalid for env={env.plugin_name}: "
                              f"indices must be < {env.n_states} (state {', '.join(env.state_names)})")
        env.success_dims = tuple(ev.success_dims)  # this run's success test (every consumer reads the env)
    if ev.optimality:  # R_t^o is computed after the simulation: refuse an env it cannot handle now
        from esrl.derivers.model_step import require_symbolic

        require_symbolic(env, "eval.optimality (the reference returns R^o of trajectory optimisation)")
    x0 = env.sample_initial_states(ev.n_initial_states, ev.initial_state_seed)
    return Prepared(cfg, env, learner, deriver, regressor, fitter, sr_data, ev, x0, n_steps)


#: the ``optional`` groups of conf/config.yaml and the default choice that may be missing (the
#: env has no chapter 5 reward / setting); any other choice of them must exist
OPTIONAL_GROUPS = {"env/reward": "{env}_ch5", "setup": "{env}", "bench": None, "combo": None, "experiment": None}


def check_optional_choices(choices: dict, config_loader) -> None:
    """ConfigError for a chosen option of an ``optional`` group that does not exist.

    Hydra skips a missing optional config without a word, so ``bench=table2_1/magmn5`` or
    ``env/reward=pendulum_ch22`` would silently run the defaults. ``choices``: the
    ``hydra.runtime.choices`` of the composed config; ``config_loader``: Hydra's (lists options)."""
    env = choices.get("env")
    for group, default in OPTIONAL_GROUPS.items():
        choice = choices.get(group)
        if choice is None or (default is not None and choice == default.format(env=env)):
            continue
        valid = _group_options(config_loader, group)
        if str(choice) not in valid:
            raise ConfigError(f"{group}={choice} does not exist; valid {group} options: {', '.join(valid)}")


def _group_options(config_loader, group: str, prefix: str = "") -> list[str]:
    """Every option of a config group, those of its subgroups as ``sub/option``."""
    out = [prefix + o for o in config_loader.get_group_options(group)]
    for sub in config_loader.list_groups(group):
        out += _group_options(config_loader, f"{group}/{sub}", f"{prefix}{sub}/")
    return out


def _check_fit_data(learner, fitter, sr_data) -> None:
    """ConfigError now if the fitter needs point sets or arrays the learner's data will not have."""
    from esrl.learners.dataset import fit_data_names

    if hasattr(learner, "fit_data_names"):
        provided = learner.fit_data_names(sr_data)
    elif hasattr(learner, "greedy_transitions"):
        provided = fit_data_names(sr_data)
    else:
        return  # fit_symbolic refuses it (no greedy transitions)
    missing = [n for n in dict.fromkeys((*fitter.needs, *fitter.needs_arrays)) if n not in provided]
    if missing:
        hint = (" (set sr_data.next_all=true)" if set(missing) <= {"next_all", "order"}
                and not hasattr(learner, "fit_data_names") else "")
        raise ConfigError(f"fitter={fitter.plugin_name} needs {', '.join(missing)} in its training data; "
                          f"learner={learner.plugin_name} provides {', '.join(sorted(provided))}{hint}")


#: what a V model capability is, and what provides it (the hints of the compose-time refusals)
CAPABILITY_HINTS = {
    "value": "V(x)",
    "grad": "the gradient dV/dx (a symbolic V from regressor=sngp, or a fuzzy V)",
    "coverage": "the coverage flags of the training samples (Algorithm 5), which fitter=proxy attaches",
}


def final_model_capabilities(deriver, learner, regressor, fitter) -> tuple[frozenset[str] | None, str]:
    """(capabilities of the V model the deriver will be bound to, who produces it).

    With a fit (a regressor, and a deriver that uses it): the regressor's model kind
    (``model_capabilities``) plus what the fitter attaches (``adds_capabilities``, e.g. the proxy
    fitter's coverage flags); None when the regressor does not declare its kind. Otherwise the
    learner's model (``model_capabilities``; empty for a learner that produces no V)."""
    if regressor is not None and getattr(deriver, "uses_fit", True):
        caps = getattr(regressor, "model_capabilities", None)
        who = f"regressor={regressor.plugin_name} fitter={fitter.plugin_name}"
        if caps is None:
            return None, who
        return frozenset(caps) | frozenset(getattr(fitter, "adds_capabilities", ())), who
    return frozenset(getattr(learner, "model_capabilities", ("value",))), f"learner={learner.plugin_name}"


def check_deriver_model(deriver, learner, regressor, fitter) -> None:
    """Refuse, before any computation, a deriver that cannot work with the V model the run will
    produce (issue 4): a missing capability (QSPD/RSPD need a gradient, Hybrid the coverage flags),
    the learner's numeric V that Hybrid falls back to, or the learned action set U that Baseline,
    Raw and Hybrid maximise over (unless ``deriver.actions`` gives one)."""
    name = f"deriver={deriver.plugin_name}"
    offered, who = final_model_capabilities(deriver, learner, regressor, fitter)
    if offered is not None:
        missing = sorted(set(deriver.requires) - set(offered))
        if not offered:
            why = " (it uses the learned V as it is, without a fit)" if not getattr(deriver, "uses_fit", True) else ""
            raise ConfigError(f"{name} needs a V model{why}; {who} produces none (use e.g. learner=fuzzy_vi)")
        if missing:
            need = "; ".join(f"{c}: {CAPABILITY_HINTS.get(c, c)}" for c in missing)
            raise ConfigError(f"{name} needs a V model with {', '.join(missing)} ({need}); {who} produces one "
                              f"with only {', '.join(sorted(offered))}")
    learned_v = bool(getattr(learner, "model_capabilities", ("value",)))
    if getattr(deriver, "needs_learned_v", False) and not learned_v:
        raise ConfigError(f"{name} needs the numeric V learned by the learner (its RHS fallback, Algorithm 5); "
                          f"learner={learner.plugin_name} learns none (use e.g. learner=fuzzy_vi)")
    if getattr(deriver, "needs_action_set", False) and not learned_v:
        raise ConfigError(f"{name} needs the action set U the V was learned on; learner={learner.plugin_name} "
                          f"learns no V and so no U: set deriver.actions (values per action dimension, "
                          f"e.g. [[-2, 0, 2]])")


def _structured(schema, node):
    try:
        # resolve while the node is still attached to the whole config, so that interpolations
        # of other keys (eval.initial_state_seed='${seed}') work
        node = OmegaConf.to_container(node, resolve=True) if isinstance(node, DictConfig) else node
        return OmegaConf.to_object(OmegaConf.merge(OmegaConf.structured(schema), node))
    except ConfigError:
        raise
    except Exception as e:
        raise ConfigError(str(e).split("\n")[0]) from None


def run(cfg: DictConfig, job_dir: str | Path) -> dict:
    """Execute one run; returns the aggregated metrics (also written to metrics.json)."""
    from esrl.evaluation.metrics import summarize
    from esrl.evaluation.simulate import simulate
    from esrl.io.atomic import write_json_atomic
    from esrl.io.mcap_log import TrajectoryWriter

    job_dir = Path(job_dir)
    job_dir.mkdir(parents=True, exist_ok=True)
    p = prepare(cfg)
    seed = int(cfg.seed)
    timings: dict[str, float] = {}

    log.info("learning V with learner=%s on env=%s", p.learner.plugin_name, p.env.plugin_name)
    t0, c0 = time.perf_counter(), time.process_time()
    learner_seed = seed if cfg.get("learner_seed") is None else int(cfg.learner_seed)
    learner_key = {k: v for k, v in _plain(cfg.learner).items() if k not in p.learner.cache_key_excludes}
    learn_cache = _stage_cache_path(cfg, "learn", {"env": _plain(cfg.env), "learner": learner_key},
                                    learner_seed=learner_seed)
    # one job computes a shared stage, the others of the sweep wait and load it (only learners
    # whose result the cache keeps: the others would just be serialised)
    with stage_lock(learn_cache if hasattr(p.learner, "restore") else None):
        learned = _load_cached_dataset(learn_cache, p.learner) if learn_cache else None
        store_learned = learn_cache is not None and learned is None
        if learned is not None:
            log.info("learner=%s: reusing the cached data set %s", p.learner.plugin_name, learn_cache)
        else:
            try:
                learned = p.learner.learn(p.env, learner_seed)
            except KeyboardInterrupt as e:
                partial = getattr(e, "dataset", None)  # e.g. trajopt: the trajectories finished so far
                if partial is not None and hasattr(partial, "save"):
                    partial.save(job_dir / "dataset.partial.npz")
                    log.warning("learning interrupted; what it finished (an incomplete data set) is in %s",
                                job_dir / "dataset.partial.npz")
                so_far = getattr(e, "model", None)  # e.g. approx_pi: V of the last complete iteration
                if so_far is not None and cfg.output.save_model and hasattr(so_far, "save"):
                    so_far.save(job_dir / model_filename(so_far))
                    log.warning("learning interrupted; the V of the last complete iteration is in %s",
                                job_dir / model_filename(so_far))
                raise
        timings["learn_s"] = time.perf_counter() - t0
        timings["learn_cpu_s"] = time.process_time() - c0
        model = learned.model
        if cfg.output.save_model and hasattr(model, "save"):
            model.save(job_dir / model_filename(model))
        dataset = learned.info.get("dataset")
        if dataset is not None and hasattr(dataset, "save"):
            dataset.save(job_dir / "dataset.npz")  # the optimal transitions, kept even if a later stage fails
        if store_learned:
            _store_in_cache(_store_cached_dataset, learn_cache, learned)  # after the job's own copy
    sr_info = None
    if p.regressor is not None and not p.deriver.uses_fit:
        # e.g. fuzzy_baseline beside the proxy derivers of a chapter-3 sweep: the fit would be thrown away
        log.info("deriver=%s uses only the learned numeric V: regressor=%s is not run", p.deriver.plugin_name,
                 p.regressor.plugin_name)
    elif p.regressor is not None:
        c0 = time.process_time()
        # (fits annotated by their fitter, e.g. proxy coverage, are not cached)
        cache = None if hasattr(p.fitter, "annotate") else _model_cache_path(cfg, p.regressor)
        cached = _load_cached_model(cache) if cache else None
        if cached is not None:
            log.info("regression: reusing the cached fit %s", cache)
            model, sr_info = cached
            if getattr(model, "actions", None) is None and learned.model is not None:
                model.actions = learned.model.actions
            model.fallback_model = learned.model  # as fit_symbolic does (fuzzy_baseline, hybrid)
            timings["regress_s"] = 0.0
            if cfg.output.save_model:
                model.save(job_dir / model_filename(model))
        else:
            model, timings["regress_s"], sr_info = fit_symbolic(p, model, seed, job_dir, cfg.output.save_model)
            if cache:
                _store_in_cache(_store_cached_model, cache, model, sr_info)
        # process CPU of the whole stage (the fit and the post-fit diagnostics; regress_s is the fit's wall time)
        timings["regress_cpu_s"] = time.process_time() - c0

    if sr_info is not None and cfg.output.save_model:
        # the fit's details (e.g. the horizon H that RSPD uses) beside model.json, so that a run
        # interrupted during its evaluation can be evaluated again (benchmarks/reevaluate.py)
        write_json_atomic(job_dir / "regression.json", _jsonable(sr_info))
    horizon = (sr_info or {}).get("horizon")
    if use_model_horizon(p.deriver.config, horizon):
        log.info("deriver=%s: horizon H = %d from the fitted model (estimated %d)", p.deriver.plugin_name,
                 p.deriver.config.horizon, int(horizon))
    elif sr_info is not None and getattr(p.deriver.config, "horizon_from_model", False) \
            and getattr(p.fitter, "plugin_name", None) == "horizon":
        log.warning("deriver=%s: the fitted model's horizon is unknown; using deriver.horizon = %d",
                    p.deriver.plugin_name, p.deriver.config.horizon)
    p.deriver.bind(p.env, model)
    writer = None
    if cfg.output.log_trajectories:
        writer = TrajectoryWriter(
            job_dir / "trajectories.mcap",
            config_yaml=OmegaConf.to_yaml(cfg, resolve=True),
            metadata=run_metadata(cfg),
        )
    log.info("simulating %d episodes x %d steps with deriver=%s", len(p.x0), p.n_steps, p.deriver.plugin_name)
    from esrl.progress import Progress

    n_batches = -(-len(p.x0) // p.eval.batch_size)
    bar = Progress(total=p.n_steps * n_batches, desc="simulate", logger=log, unit="step",
                   interactive=cfg.output.progress_bar)
    t0, c0 = time.perf_counter(), time.process_time()
    try:
        sim = simulate(p.env, p.deriver, p.x0, p.n_steps, writer=writer, value_fn=model.value,
                       batch_size=p.eval.batch_size, progress=bar,
                       success_window=p.eval.success_steps, success_band=p.eval.success_band)
    finally:
        if writer is not None:
            writer.close()
    timings["simulate_s"] = time.perf_counter() - t0
    timings["simulate_cpu_s"] = time.process_time() - c0

    reference = statuses = None
    if p.eval.optimality:
        reference, statuses = reference_stage(cfg, p, timings)
    metrics = summarize(p.env, sim.states, sim.rewards, runtimes=sim.runtimes, reference_returns=reference,
                        window=p.eval.success_steps, band=p.eval.success_band)
    if reference is not None:
        # which R_t^o exist: a failed optimisation's O_t is NaN and left out of O_m (counted here)
        metrics["per_trajectory"]["reference_status"] = list(statuses)
        metrics["per_trajectory"]["reference_return"] = [float(r) for r in reference]  # R_t^o (NaN: failed)
        metrics["aggregate"]["n_reference_failed"] = int(sum(s != "ok" for s in statuses))
    out = {
        "env": p.env.plugin_name,
        "learner": p.learner.plugin_name,
        "deriver": p.deriver.plugin_name,
        "seed": seed,
        "tag": cfg.tag,
        "status": "ok",
        "config_hash": config_hash(cfg),
        "meta": OmegaConf.to_container(cfg.meta, resolve=True) if cfg.get("meta") else {},
        "symbolic_model": "symbolic" in getattr(model, "capabilities", ()),
        "learner_info": _jsonable(learned.info),
        "regressor": p.regressor.plugin_name if p.regressor is not None else None,
        "fitter": p.fitter.plugin_name if p.fitter is not None else None,
        "regression": sr_info,
        "timings": timings,
        **metrics,
    }
    write_json_atomic(job_dir / "metrics.json", out)
    print(results_table(out))
    return out


def reference_stage(cfg: DictConfig, p: Prepared, timings: dict[str, float] | None = None):
    """R_t^o of every evaluation initial state (trajectory optimisation, or the stage cache).

    Returns (returns, statuses); adds ``reference_s``/``reference_cpu_s`` to ``timings``. Its own
    function so that a long reference stage can run in a separate process beside the sweep's first
    job (``benchmarks/precompute_references.py``), which then finds it in the cache."""
    from esrl.trajopt.sampler import reference_returns

    timings = {} if timings is None else timings
    t0, c0 = time.perf_counter(), time.process_time()
    log.info("optimality: trajectory optimisation from %d initial states", len(p.x0))
    ref_cfg = p.learner.trajopt_config(p.env) if hasattr(p.learner, "trajopt_config") else None
    # seeded by the evaluation states, not the model: every model of a table is compared with
    # the same optimal returns R_t^o
    ref_seed = int(p.eval.initial_state_seed)
    ref_cache = _stage_cache_path(cfg, "reference", {"env": _plain(cfg.env), "trajopt": repr(ref_cfg)},
                                  x0=p.x0.tolist(), n_steps=int(p.n_steps), seed=ref_seed)
    with stage_lock(ref_cache):
        cached_ref = _load_cached_reference(ref_cache, len(p.x0)) if ref_cache else None
        if cached_ref is not None:
            log.info("optimality: reusing the cached reference returns %s", ref_cache)
            reference, statuses = cached_ref
        else:
            reference, statuses = reference_returns(p.env, p.x0, p.n_steps, ref_cfg, seed=ref_seed)
            if ref_cache:
                _store_in_cache(_store_cached_reference, ref_cache, reference, statuses)
    timings["reference_s"] = time.perf_counter() - t0
    timings["reference_cpu_s"] = time.process_time() - c0
    failed = [s for s in statuses if s != "ok"]
    if failed:
        log.warning("optimality: %d reference optimisations failed (%s); their O_t is NaN",
                    len(failed), ", ".join(sorted(set(failed))))
    return reference, statuses


def model_horizon(deriver_config, estimated) -> int:
    """ESRL (5.4): the plan length H for the deriver from the horizon estimated for the chosen
    model, raised to the deriver's ``min_model_horizon`` (1 when it has none)."""
    floor = int(getattr(deriver_config, "min_model_horizon", 1))
    return max(1, floor, int(estimated))


def use_model_horizon(deriver_config, estimated) -> bool:
    """Set the deriver's plan length from the fitted model's estimated horizon (model_horizon)
    when the deriver takes it (``horizon_from_model``) and the fit estimated one; whether it did."""
    if estimated is None or not getattr(deriver_config, "horizon_from_model", False):
        return False
    deriver_config.horizon = model_horizon(deriver_config, estimated)
    return True


def fit_symbolic(p: Prepared, numeric_model: Any, seed: int, job_dir: Path, save: bool):
    """Regress a V model on data sampled from the learned numeric V (chapters 2.2.4 and 4)."""
    from esrl.io.atomic import write_json_atomic
    from esrl.learners.dataset import build_fit_data

    if hasattr(p.learner, "fit_data"):  # a learner with its own data set (trajectory optimisation)
        support = "sobol" if p.sr_data.support == "current" else p.sr_data.support
        data = p.learner.fit_data(p.env, support=support, n_support=p.sr_data.n_support, seed=p.sr_data.seed)
    else:
        data = build_fit_data(p.env, p.learner, numeric_model, p.sr_data)
    log.info("regressing V with regressor=%s fitter=%s on %d samples", p.regressor.plugin_name,
             p.fitter.plugin_name, len(data.point_sets["current"]))
    if hasattr(p.regressor, "bind_closed_loop"):
        # model selection by a closed-loop check on validation states (e.g. SNGP select=closed_loop);
        # the evaluation states are passed only so that the check can refuse to share them
        p.regressor.bind_closed_loop(p.env, p.deriver, p.n_steps, p.eval.success_steps, p.eval.success_band,
                                     eval_states=p.x0,
                                     actions=getattr(numeric_model, "actions", None),
                                     fallback_model=numeric_model)
    t0 = time.perf_counter()
    result = p.regressor.fit(data, p.fitter, seed)
    elapsed = time.perf_counter() - t0
    model = result.model
    if getattr(model, "actions", None) is None and numeric_model is not None:
        model.actions = numeric_model.actions  # the Baseline deriver maximises over U
    # the Hybrid derivers of chapter 3 fall back to the learned numeric V
    model.fallback_model = numeric_model
    if hasattr(p.fitter, "annotate"):
        # e.g. the proxy fitter attaches coverage flags of the training samples (Hybrid derivers)
        p.fitter.annotate(model, data)
    if save and hasattr(model, "save"):
        model.save(job_dir / model_filename(model))
        write_json_atomic(job_dir / "pareto.json", [
            {k: v for k, v in entry.items() if k in ("complexity", "fitness")} for entry in result.pareto])
    if result.info.get("stop") == "interrupted":
        # Ctrl-C during the evolution: the best model so far is saved above; stop the run here
        log.warning("regression interrupted; the best model so far is in %s", job_dir)
        raise KeyboardInterrupt("regression interrupted (best model so far saved)")
    # MSE_m of chapter 4: the mean squared Bellman residual V(x) - gamma V(x*) - r of (4.18),
    # the quantity the MSE Baseline minimises; also the error against the targets V^D.
    v_cur = model.value(data.point_sets["current"])
    v_next = model.value(data.point_sets["next"])
    mse = float(np.mean((v_cur - data.gamma * v_next - data.arrays["reward"]) ** 2))
    mse_target = float(np.mean((v_cur - data.arrays["target"]) ** 2))
    info = {"fitness": float(result.fitness), "mse": mse, "mse_to_target": mse_target, "runtime_s": elapsed,
            **_jsonable(result.info)}
    # The final model's fit details (e.g. the horizon H of the horizon-weighted fitness)
    final = final_fit_info(p.fitter, model, data)
    info.update({k: v for k, v in final.items() if k in ("horizon", "objective", "n_region")})
    return model, elapsed, info


# Loaders of cached models, by a kind name stored beside the file (never a class path).
def _model_loaders() -> dict[str, Any]:
    from esrl.models.symbolic import SymbolicV
    from esrl.regressors.fuzzy_bf import FuzzyBFV

    return {"symbolic_v": SymbolicV.load, "fuzzy_bf_v": FuzzyBFV.load}


def _plain(node: Any) -> Any:
    return OmegaConf.to_container(node, resolve=True) if isinstance(node, DictConfig) else node


def _stage_cache_path(cfg: DictConfig, stage: str, keys: dict, **extra: Any) -> Path | None:
    """``<output.stage_cache_dir>/<stage>-<digest>`` of everything the stage's result depends on."""
    if not cfg.output.get("stage_cache_dir"):
        return None
    import hashlib
    import json

    text = json.dumps({"stage": stage, **keys, **extra}, sort_keys=True, default=str)
    return Path(cfg.output.stage_cache_dir).expanduser() / f"{stage}-{hashlib.sha256(text.encode()).hexdigest()[:24]}"


def _store_in_cache(store, path: Path, *args: Any) -> None:
    """A shared cache is an optimisation: failing to write it (full disk, read-only or bad
    directory) is logged and the run goes on with its own results."""
    try:
        store(path, *args)
    except OSError as e:
        log.warning("could not write the cache %s (%s: %s); the run goes on without it", path,
                    type(e).__name__, e)


def _load_cached_dataset(path: Path, learner: Any):
    """A learner result rebuilt from a cached trajectory data set (only learners that keep one)."""
    from esrl.io.atomic import read_json
    from esrl.learners.base import LearnResult
    from esrl.trajopt.sampler import TrajectoryDataset

    index = path / "index.json"
    if not index.exists() or not hasattr(learner, "restore"):
        return None
    ds = TrajectoryDataset.load(path / "dataset.npz")
    learner.restore(ds)  # what learn() leaves behind for fit_data(), with this run's settings
    info = dict(read_json(index).get("info", {}))
    info.update({"dataset": ds, "cached": True})
    return LearnResult(model=None, info=info)


def _store_cached_dataset(path: Path, learned: Any) -> None:
    from esrl.io.atomic import write_json_atomic

    ds = learned.info.get("dataset")
    if learned.model is not None or ds is None or not hasattr(ds, "save"):
        return  # only data-set learners (trajopt); the fuzzy learners are quick to rerun
    path.mkdir(parents=True, exist_ok=True)
    ds.save(path / "dataset.npz")
    info = {k: v for k, v in learned.info.items() if k != "dataset"}
    write_json_atomic(path / "index.json", {"info": _jsonable(info)})  # last: marks complete


def _load_cached_reference(path: Path, n: int):
    from esrl.io.atomic import read_json

    index = path / "index.json"
    if not index.exists():
        return None
    meta = read_json(index)
    with np.load(path / "returns.npz", allow_pickle=False) as z:
        returns = np.array(z["returns"], dtype=np.float64)
    statuses = [str(s) for s in meta.get("statuses", [])]
    if len(returns) != n or len(statuses) != n:
        return None
    return returns, statuses


def _store_cached_reference(path: Path, returns: np.ndarray, statuses: list[str]) -> None:
    from esrl.io.atomic import atomic_binary_file, write_json_atomic

    path.mkdir(parents=True, exist_ok=True)
    # a unique temporary file: the first jobs of a sweep finish the same reference at about the
    # same time, and a shared temporary name let their writes interleave
    with atomic_binary_file(path / "returns.npz") as f:
        np.savez(f, returns=np.asarray(returns, dtype=np.float64))
    write_json_atomic(path / "index.json", {"statuses": list(statuses)})  # last: marks complete


def _model_cache_path(cfg: DictConfig, regressor: Any = None) -> Path | None:
    """``<output.model_cache_dir>/<digest>`` of what the fit depends on: env, learner, sr_data,
    regressor, fitter, seed and learner_seed (when set). A regressor whose kept model depends on the run's closed loop
    (``regressor.selects_closed_loop``, e.g. SNGP ``select: closed_loop``, which ranks its
    restarts by simulating the run's deriver) adds the deriver and the success test to the key,
    so that e.g. a fuzzy_baseline job never hands its selection to a raw job; every other key is
    unchanged (the caches of the thesis settings stay valid)."""
    if not cfg.output.model_cache_dir:
        return None
    import hashlib

    keys = {k: _plain(cfg[k]) for k in ("env", "learner", "sr_data", "regressor", "fitter")}
    keys["seed"] = int(cfg.seed)
    if cfg.get("learner_seed") is not None:  # the learner's data (e.g. trajopt samples) depend on it;
        keys["learner_seed"] = int(cfg.learner_seed)  # only when set, so the older keys stay valid
    if getattr(regressor, "selects_closed_loop", False):
        keys["closed_loop"] = {"deriver": _plain(cfg.deriver),
                               "eval": {k: _plain(cfg.eval[k]) for k in ("t_sim", "success_steps", "success_band")}}
        if cfg.eval.get("success_dims") is not None:  # only when set, so the older keys stay valid
            keys["closed_loop"]["eval"]["success_dims"] = _plain(cfg.eval.success_dims)
    digest = hashlib.sha256(OmegaConf.to_yaml(OmegaConf.create(keys)).encode()).hexdigest()[:24]
    return Path(cfg.output.model_cache_dir).expanduser() / digest


def _load_cached_model(path: Path):
    from esrl.io.atomic import read_json

    index = path / "index.json"
    if not index.exists():
        return None
    meta = read_json(index)
    loader = _model_loaders().get(meta.get("kind"))
    if loader is None:
        return None
    return loader(path / meta["file"]), meta.get("info", {})


def _store_cached_model(path: Path, model: Any, info: dict) -> None:
    from esrl.io.atomic import write_json_atomic
    from esrl.models.symbolic import SymbolicV
    from esrl.regressors.fuzzy_bf import FuzzyBFV

    kind = "symbolic_v" if isinstance(model, SymbolicV) else "fuzzy_bf_v" if isinstance(model, FuzzyBFV) else None
    if kind is None:
        return
    path.mkdir(parents=True, exist_ok=True)
    name = model_filename(model)
    model.save(path / name)
    write_json_atomic(path / "index.json", {"kind": kind, "file": name, "info": info})  # last: marks complete


def config_hash(cfg: DictConfig) -> str:
    """Hash of the resolved run config (without ``resume``): identifies a job's results."""
    import hashlib

    data = OmegaConf.to_container(cfg, resolve=True)
    data.pop("resume", None)
    text = OmegaConf.to_yaml(OmegaConf.create(data))
    return hashlib.sha256(text.encode()).hexdigest()


def completed_results(cfg: DictConfig, job_dir: str | Path) -> dict | None:
    """The metrics of an earlier complete run of this exact config in ``job_dir``, if any."""
    from esrl.io.atomic import read_json

    path = Path(job_dir) / "metrics.json"
    if not path.exists():
        return None
    try:
        m = read_json(path)
    except ValueError:
        return None
    if m.get("status") != "ok" or m.get("config_hash") != config_hash(cfg):
        return None
    if cfg.output.log_trajectories and not (Path(job_dir) / "trajectories.mcap").exists():
        return None
    return m


#: how many times the final model's fit is solved again when it fails (final_fit_info)
FINAL_FIT_RETRIES = 2


def final_fit_info(fitter, model, data) -> dict:
    """Re-evaluate the fitter on the final model's features and return its info (JSON-safe)."""
    if not hasattr(model, "features"):
        return {}
    try:
        feats = {name: model.features(data.point_sets[name]) for name in fitter.needs if name in data.point_sets}
        fitter.bind(data)
        # the evolution may have scored this model warm; a cold solve of it can fail numerically
        # (HiGHS "unknown"), so the LP fitters get their fallback solvers here
        with robust_solves():
            res = fitter.fit(feats)
            for _ in range(FINAL_FIT_RETRIES):
                if res.feasible:
                    break
                # the next call starts from the basis the failed one reached
                log.info("final fit of the chosen model failed (%s); solving again", res.reason)
                res = fitter.fit(feats)
    except Exception as e:  # diagnostics only: never fail the run here
        log.warning("final fit info unavailable (%s: %s)", type(e).__name__, e)
        return {}
    if not res.feasible:
        log.warning("final fit of the chosen model failed (%s): its details (e.g. the horizon H) are unknown",
                    res.reason)
    out = {}
    for k, v in res.info.items():
        if isinstance(v, (int, float, np.integer, np.floating)):
            out[k] = v.item() if hasattr(v, "item") else v
        elif isinstance(v, dict) and k == "n_region":
            out[k] = {str(a): int(b) for a, b in v.items()}
    return out


def model_filename(model: Any) -> str:
    return getattr(model, "default_filename", "model.json")


def run_metadata(cfg: DictConfig) -> dict[str, str]:
    meta = {"seed": str(cfg.seed), "tag": str(cfg.tag)}
    for kind in registry.KINDS:
        node = cfg.get(kind) if kind != "reward" else (cfg.env or {}).get("reward")
        if node is not None and "name" in node:
            meta[kind] = str(node["name"])
    return meta


def _jsonable(info: dict) -> dict:
    out = {}
    for k, v in info.items():
        if isinstance(v, (np.floating, np.integer)):
            v = v.item()
        if isinstance(v, (int, float, str, bool)) or v is None:
            out[k] = v
    return out


def results_table(m: dict) -> str:
    agg = m.get("aggregate", m)
    rows = [
        ("env", m["env"]), ("learner", m["learner"]), ("deriver", m["deriver"]),
        ("episodes", agg.get("n_trajectories")),
        ("mean return", agg.get("mean_return")), ("median return", agg.get("median_return")),
        ("mean D (scaled)", agg.get("mean_final_distance")),
        ("success rate [%]", agg.get("success_percent")),
        ("mean / median optimality [%]", None if agg.get("mean_optimality_percent") is None else
         f"{agg['mean_optimality_percent']:.2f} / {agg['median_optimality_percent']:.2f}"),
        ("regressor / fitter", None if not m.get("regressor") else f"{m['regressor']} / {m['fitter']}"),
        ("fitness / horizon H", None if not m.get("regression") else
         f"{m['regression'].get('fitness')} / {m['regression'].get('horizon', '-')}"),
        ("learn time [s]", m["timings"].get("learn_s")),
        ("simulate time [s]", m["timings"].get("simulate_s")),
    ]
    rows = [(k, v) for k, v in rows if v is not None]
    width = max(len(k) for k, _ in rows)
    lines = ["", "esrl results", "-" * (width + 16)]
    for k, v in rows:
        if isinstance(v, float):
            v = f"{v:.4f}" if abs(v) < 1e4 else f"{v:.2f}"
        lines.append(f"{k:<{width}}  {v}")
    return "\n".join(lines)

