"""Typed schema of the top-level run configuration (everything outside the plugin groups)."""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Optional

from esrl.envs.base import check_state_indices
from esrl.learners.dataset import SampleConfig
from esrl.registry import ConfigError


@dataclass
class EvalConfig:
    """How a derived policy is evaluated (thesis: N runs from random initial states)."""

    n_initial_states: int = 50
    # Initial states come from their own seed, so every method of a table sees the same ones.
    initial_state_seed: int = 12345
    t_sim: float = 10.0  # simulated seconds per episode
    batch_size: int = 50  # episodes simulated (and logged) together
    success_steps: int = 25  # the last 25 steps ...
    success_band: float = 0.05  # ... within 5 % of the state range around the goal
    # ... in these state dims (null: the env's success_dims; the drone's are its position)
    success_dims: Optional[list[int]] = None
    # Optimality O_t = R_t^o / R_t (chapter 5): run trajectory optimisation from every
    # evaluation initial state over the same horizon for the reference returns R_t^o.
    optimality: bool = False

    def __post_init__(self) -> None:
        if self.initial_state_seed < 0:
            raise ConfigError(f"eval.initial_state_seed = {self.initial_state_seed} is invalid: must be an integer >= 0")
        if self.n_initial_states < 1:
            raise ConfigError(f"eval.n_initial_states = {self.n_initial_states} is invalid: must be >= 1")
        if not self.t_sim > 0:
            raise ConfigError(f"eval.t_sim = {self.t_sim} is invalid: must be > 0")
        if self.batch_size < 1:
            raise ConfigError(f"eval.batch_size = {self.batch_size} is invalid: must be >= 1")
        if self.success_steps < 1:
            raise ConfigError(f"eval.success_steps = {self.success_steps} is invalid: must be >= 1")
        if not 0 < self.success_band < 1:
            raise ConfigError(f"eval.success_band = {self.success_band} is invalid: must be in (0, 1)")
        self.success_dims = check_state_indices("eval.success_dims", self.success_dims, "the env's")


@dataclass
class OutputConfig:
    log_trajectories: bool = True  # write trajectories.mcap
    save_model: bool = True
    progress_bar: Optional[bool] = None  # None: only in an interactive single run
    # Directory of fitted V models shared between jobs: a job whose env, learner, sr_data,
    # regressor, fitter and seed match a cached fit loads it instead of fitting again (e.g. the
    # SR-Baseline/SR-Grid/SR-Cheby/QSPD rows of Table 2.2 share one fit per seed). "" = off.
    model_cache_dir: str = ""
    # Directory of stage results shared between jobs that would compute them identically: the
    # trajectory-optimisation data set (same env, learner and learner_seed) and the optimality
    # reference returns (same env, trajectory optimiser and evaluation states). The 15 models of
    # Tables 5.3/5.5/5.7 share one data set and one reference, so only the first job computes
    # them. Stored as plain .npz/.json data. "" = off.
    stage_cache_dir: str = ""


@dataclass
class RunConfig:
    """Top-level keys. Plugin groups (env, learner, deriver, ...) are composed by Hydra."""

    seed: int = 0
    # In a multirun, skip jobs whose complete results already exist for the same config
    # (rerun the sweep with the same hydra.sweep.dir to continue an interrupted one).
    resume: bool = False
    # Index of a model within a method's sweep (Tables 4.2/4.4: the SNGP seed, or the BF grid
    # 61 - 2 r of Table 4.1 through the ${esrl_bf_grid:r,n} resolver).
    replicate: int = 0
    # If > 0: this method has only that many replicates; jobs with replicate >= replicates are
    # refused before any work (so a sweep over replicate does not repeat deterministic methods).
    replicates: int = 0
    # Seed of the learning stage only (e.g. trajectory-optimisation sampling); null: ``seed``.
    # Chapter 5 fixes it so that the 15 models of a table (seed = replicate) share one data set.
    learner_seed: Optional[int] = None
    eval: EvalConfig = field(default_factory=EvalConfig)
    output: OutputConfig = field(default_factory=OutputConfig)
    # Name of the thesis table/setting this run belongs to (set by experiment configs).
    tag: str = ""
    # How symbolic-regression training data are drawn from the learned V (when regressor is set).
    sr_data: SampleConfig = field(default_factory=SampleConfig)
    # Free-form facts an experiment records (thesis numbers to compare with, method labels).
    meta: Any = field(default_factory=dict)
    env: Any = None
    learner: Any = None
    deriver: Any = None
    regressor: Any = None
    fitter: Any = None


def thesis_bf_grid(replicate: int, n_dims: int) -> list[int]:
    """Table 4.1's BF grids 61x61, 59x59, ..., 11x11: replicate r -> [61 - 2r] * n_dims."""
    r = int(replicate)
    if not 0 <= r <= 25:
        raise ConfigError(f"replicate = {r} is invalid for the BF grids of Table 4.1: valid 0..25 "
                          f"(61x61 down to 11x11)")
    return [61 - 2 * r] * int(n_dims)


def register_schema() -> None:
    from hydra.core.config_store import ConfigStore
    from omegaconf import OmegaConf

    ConfigStore.instance().store(name="esrl_schema", node=RunConfig)
    if not OmegaConf.has_resolver("esrl_bf_grid"):
        OmegaConf.register_new_resolver("esrl_bf_grid", thesis_bf_grid)
