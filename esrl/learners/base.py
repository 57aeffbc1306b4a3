"""The learner interface: env -> a V model (and, for some learners, a transition data set)."""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any


from esrl.models.base import VModel


@dataclass
class LearnResult:
    model: VModel
    info: dict[str, Any] = field(default_factory=dict)  # iterations, residual, runtime, ...


class Learner:
    #: config keys the learned result does not depend on: left out of the pipeline's stage-cache
    #: key, so that changing them reuses a cached result (the learner's ``restore`` applies them)
    cache_key_excludes: tuple = ()

    def learn(self, env, seed: int) -> LearnResult:
        raise NotImplementedError
