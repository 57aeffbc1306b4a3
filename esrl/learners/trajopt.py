"""Trajectory-optimisation sampling learner (thesis section 5.2, Tables 5.2, 5.4, 5.6).

``learner=trajopt`` produces no V model: it collects optimal transitions
(x_k, u*_k, x*_{k+1}, rho_k) by optimising trajectories from quasi-random initial states (see
``esrl.trajopt``). ``learn(env, seed)`` returns ``LearnResult(model=None, info)`` with
``info["dataset"]`` a :class:`~esrl.trajopt.sampler.TrajectoryDataset`; ``fit_data`` turns the
last data set into the fitters' :class:`~esrl.fitters.base.FitData` (names as
``esrl.learners.dataset``), with ``target`` the discounted return-to-go along each optimal
trajectory (a V^D estimate).

Minimum numbers of samples / trajectories (train, test), thesis tables:

* pendulum (Table 5.2): 1000 / 20, 1000 / 20 (the defaults);
* magman (Table 5.4): 500 / 20, 500 / 20;
* drone (Table 5.6, garbled in the text, read as): 1500 / 15, 5000 / 30.

The evaluation horizon T_sim / dt bounds N (``horizon_max = 0``): pendulum 3 s / 0.02,
magman 1 s / 0.005, drone 3 s / 0.01 (Tables 5.2, 5.4, 5.6).
"""
from __future__ import annotations

import dataclasses
import logging
import time
from dataclasses import dataclass, field

import numpy as np

from esrl.learners.base import Learner, LearnResult
from esrl.registry import ConfigError, register
from esrl.trajopt.horizon import TrajOptConfig
from esrl.trajopt.sampler import CollectTargets, TrajectoryDataset, collect

log = logging.getLogger(__name__)

#: thesis simulation time T_sim [s] per env plugin name (Tables 5.2, 5.4, 5.6)
T_SIM = {"pendulum": 3.0, "magman": 1.0, "drone": 3.0}
#: thesis minimum numbers (train samples, train trajectories, test samples, test trajectories)
THESIS_TARGETS = {"pendulum": (1000, 20, 1000, 20), "magman": (500, 20, 500, 20), "drone": (1500, 15, 5000, 30)}


@dataclass
class TrajOptLearnerConfig:
    """Defaults: the pendulum of Table 5.2."""

    gamma: float = 0.95
    n_train_samples: int = 1000
    n_train_trajectories: int = 20
    n_test_samples: int = 1000
    n_test_trajectories: int = 20
    #: quasi-random initial states: sobol | halton (scrambled, seeded) | uniform
    sampler: str = "sobol"
    #: N_max in steps; 0: T_sim / dt with the thesis T_sim of the env (3 s if unknown)
    horizon_max: int = 0
    #: give up after drawing this many initial states; 0: 5 x the trajectories needed
    max_initial_states: int = 0
    #: added to the learn() seed (quasi-random sequence and random starts)
    seed: int = 0
    #: training samples of the env's absorbing states added to the fit data (beyond the thesis;
    #: TrajectoryDataset.fit_data): the crashed drone's exact value rho / (1 - gamma). 0 = thesis
    absorbing_samples: int = 0
    trajopt: TrajOptConfig = field(default_factory=TrajOptConfig)

    def __post_init__(self) -> None:
        if not (0.0 <= self.gamma <= 1.0):
            raise ConfigError(f"gamma = {self.gamma} is invalid: must be in [0, 1]")
        for name in ("n_train_samples", "n_train_trajectories", "n_test_samples", "n_test_trajectories"):
            v = getattr(self, name)
            if isinstance(v, bool) or int(v) != v or v < 0:
                raise ConfigError(f"{name} = {v} is invalid: must be an integer >= 0")
        if self.n_train_trajectories < 1:
            raise ConfigError(f"n_train_trajectories = {self.n_train_trajectories} is invalid: must be >= 1")
        if self.sampler not in ("sobol", "halton", "uniform"):
            raise ConfigError(f"sampler = {self.sampler!r} is invalid; valid: sobol, halton, uniform")
        if isinstance(self.absorbing_samples, bool) or int(self.absorbing_samples) != self.absorbing_samples \
                or self.absorbing_samples < 0:
            raise ConfigError(f"absorbing_samples = {self.absorbing_samples} is invalid: must be an integer >= 0")
        if self.absorbing_samples and not self.gamma < 1.0:
            raise ConfigError(f"absorbing_samples = {self.absorbing_samples} needs gamma < 1 (their value is "
                              f"rho / (1 - gamma)); gamma = {self.gamma}")
        for name in ("horizon_max", "max_initial_states"):
            v = getattr(self, name)
            if isinstance(v, bool) or int(v) != v or v < 0:
                raise ConfigError(f"{name} = {v} is invalid: must be an integer >= 0 (0: default)")
        if isinstance(self.trajopt, dict):
            self.trajopt = TrajOptConfig(**self.trajopt)


@register("learner", "trajopt", config=TrajOptLearnerConfig)
class TrajOptLearner(Learner):
    """Optimal-trajectory sampling; the data set is ``info["dataset"]``."""

    model_capabilities: tuple = ()
    #: the optimiser minimises the undiscounted cost (5.2): gamma only goes with the data set to the
    #: fit, so a cached data set serves every gamma (the drone's takes half an hour to sample)
    cache_key_excludes = ("gamma", "absorbing_samples")  # absorbing_samples: added at fit time only

    def __init__(self, config: TrajOptLearnerConfig):
        self.config = config
        self.dataset: TrajectoryDataset | None = None

    def check_env(self, env) -> None:
        """ConfigError now (before any optimisation) if the env has no symbolic model or
        trajopt.state_dims names no state of it."""
        from esrl.derivers.model_step import require_symbolic

        require_symbolic(env, "learner=trajopt")
        if self.config.absorbing_samples and env.to_absorbing(np.asarray(env.goal, dtype=np.float64)[None]) is None:
            raise ConfigError(f"learner=trajopt: absorbing_samples = {self.config.absorbing_samples} is invalid for "
                              f"env={env.plugin_name}: it has no absorbing states; use absorbing_samples=0")
        dims = self.config.trajopt.state_dims
        if dims is not None and any(d >= env.n_states for d in dims):
            raise ConfigError(f"learner=trajopt: trajopt.state_dims = {list(dims)} is invalid for env="
                              f"{env.plugin_name}: indices must be < {env.n_states} "
                              f"(state {', '.join(env.state_names)})")
        # trajopt_config() replaces trajopt.horizon_max by the learner's N_max: a changed value
        # would be ignored without a word
        given, default = self.config.trajopt.horizon_max, TrajOptConfig().horizon_max
        N = self.trajopt_config(env).horizon_max
        if given != default and given != N:
            raise ConfigError(f"learner=trajopt: trajopt.horizon_max = {given} is not used; the longest horizon "
                              f"N_max is learner.horizon_max (now {self.config.horizon_max}"
                              f"{': T_sim / dt = ' + str(N) if self.config.horizon_max == 0 else ''}): "
                              f"set learner.horizon_max={given} instead")

    def trajopt_config(self, env) -> TrajOptConfig:
        c = self.config
        N = c.horizon_max
        if N == 0:
            t_sim = T_SIM.get(getattr(env.config, "name", ""), 3.0)
            N = int(round(t_sim / env.dt))
        cfg = c.trajopt
        if cfg.horizon_max != N:
            cfg = dataclasses.replace(cfg, horizon_max=N, horizon_min=min(cfg.horizon_min, N))
        return cfg

    def learn(self, env, seed: int) -> LearnResult:
        c = self.config
        t0 = time.perf_counter()
        cfg = self.trajopt_config(env)
        targets = CollectTargets(c.n_train_samples, c.n_train_trajectories, c.n_test_samples, c.n_test_trajectories)
        s = int(seed) + int(c.seed)
        ds = collect(env, cfg, targets, sampler=c.sampler, seed=s, gamma=c.gamma,
                     max_initial_states=c.max_initial_states or None)
        self.dataset = ds
        info = {"dataset": ds, "runtime_s": time.perf_counter() - t0, "horizon_max": cfg.horizon_max,
                **ds.summary()}
        log.info("trajopt: done: %s in %.1f s", ds.summary(), info["runtime_s"])
        return LearnResult(model=None, info=info)

    def restore(self, ds: TrajectoryDataset) -> None:
        """Adopt a cached data set as if ``learn`` had made it, with this run's gamma (the one key
        of ``cache_key_excludes``: the samples do not depend on it)."""
        ds.gamma = float(self.config.gamma)
        self.dataset = ds

    def fit_data_names(self, sr_data=None) -> frozenset[str]:
        """The point sets and arrays of ``fit_data`` (checked against the fitter's needs early)."""
        return TrajectoryDataset.FIT_DATA_NAMES

    def fit_data(self, env, support: str = "sobol", n_support: int = 500, seed: int = 0):
        """FitData of the last ``learn`` (see TrajectoryDataset.fit_data)."""
        if self.dataset is None:
            raise RuntimeError("learner=trajopt: call learn(env, seed) before fit_data")
        return self.dataset.fit_data(env, support=support, n_support=n_support, seed=seed,
                                     absorbing_samples=self.config.absorbing_samples)


def thesis_targets(env_name: str) -> dict:
    """Config overrides with the thesis minimum numbers of samples / trajectories for an env."""
    a, b, c, d = THESIS_TARGETS[env_name]
    return {"n_train_samples": a, "n_train_trajectories": b, "n_test_samples": c, "n_test_trajectories": d}


__all__ = ["TrajOptLearner", "TrajOptLearnerConfig", "THESIS_TARGETS", "T_SIM", "thesis_targets"]

