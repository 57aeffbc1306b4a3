"""The deriver interface: (env, V model) -> a policy, batched over states.

Lifecycle: ``bind(env, model)`` once, ``reset(x0)`` at the start of a batch of episodes,
then ``act(x)`` every step. ``requires`` names the model capabilities the deriver needs;
``check_model`` refuses a model that lacks one, with a message saying what is needed.
"""
from __future__ import annotations

import numpy as np

from esrl.registry import ConfigError


class Deriver:
    requires: frozenset[str] = frozenset({"value"})
    #: False for a deriver that never uses the fitted symbolic model (it works from the learned
    #: numeric V alone): the pipeline then skips the regression
    uses_fit: bool = True

    def __init__(self, config):
        self.config = config
        self.env = None
        self.model = None

    def check_model(self, model) -> None:
        missing = set(self.requires) - set(getattr(model, "capabilities", ()))
        if missing:
            raise ConfigError(
                f"deriver={self.plugin_name} needs a V model with {', '.join(sorted(missing))}; "
                f"{type(model).__name__} offers only {', '.join(sorted(model.capabilities))}")

    def bind(self, env, model) -> None:
        self.check_model(model)
        self.env, self.model = env, model

    def reset(self, x0: np.ndarray) -> None:
        pass

    def act(self, x: np.ndarray) -> np.ndarray:
        raise NotImplementedError
