"""Baseline policy derivation, thesis section 2.2.1, (2.1):

    pi(x) in argmax_{u in U} [ rho(x, u, f(x, u)) + gamma V(f(x, u)) ]

over the same discrete action set U on which V was learned (``model.actions``), unless the
config gives ``actions``. Batched over states; ties go to the first maximising action of U.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from esrl.derivers import bellman
from esrl.derivers.base import Deriver
from esrl.registry import ConfigError, register


def check_gamma(gamma: float) -> None:
    if not (0.0 <= gamma <= 1.0):
        raise ConfigError(f"gamma = {gamma} is invalid: must be in [0, 1]")


@dataclass
class BaselineConfig:
    #: discount factor of the right-hand side G_x(u). Experiments set it equal to the
    #: learner's gamma (thesis Table 2.1); the default is the 1-DOF pendulum's.
    gamma: float = 0.9999
    #: optional override of U: values per action dimension (a single list applies to all
    #: dimensions). Empty: use the action set the V model was learned on (model.actions).
    actions: list[Any] = field(default_factory=list)
    #: bound on (state, action) pairs per env.step call
    max_pairs: int = bellman.DEFAULT_MAX_PAIRS
    #: not used by this deriver: accepted so that the Table 2.1 bench presets, which set the
    #: refined grid of the grid deriver, compose with either deriver
    grid_points: list[int] = field(default_factory=list)

    def __post_init__(self) -> None:
        check_gamma(self.gamma)
        if self.max_pairs < 1:
            raise ConfigError(f"max_pairs = {self.max_pairs} is invalid: must be >= 1")
        if self.actions:
            self.actions = bellman.parse_action_values(self.actions, "actions")


@register("deriver", "baseline", config=BaselineConfig)
class BaselineDeriver(Deriver):
    requires = frozenset({"value"})

    def __init__(self, config: BaselineConfig):
        super().__init__(config)
        self.actions: np.ndarray | None = None  # U (M, m) after bind

    @property
    def needs_action_set(self) -> bool:
        """True when U comes from the V model (model.actions), i.e. no ``actions`` override."""
        return not self.config.actions

    def _override_actions(self, env) -> np.ndarray:
        return bellman.override_action_set(self.config.actions, env, "deriver=baseline")

    def check_env(self, env) -> None:
        """Refuse an ``actions`` override that does not fit the env (before learning)."""
        if self.config.actions:
            self._override_actions(env)

    def bind(self, env, model) -> None:
        super().bind(env, model)
        self.actions = (self._override_actions(env) if self.config.actions
                        else bellman.learned_action_set(model, env, "deriver=baseline"))

    def act(self, x: np.ndarray) -> np.ndarray:
        return bellman.greedy_action(self.env, self.model, x, self.actions, self.config.gamma, self.config.max_pairs)
