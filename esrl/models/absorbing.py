"""A V model that values the env's absorbing states exactly (beyond the thesis).

Some envs have states the episode can never leave (``env.frozen``): the crashed drone lies where
it hit the ground, velocities included, for the rest of the episode. Their value is known without
any fit: the frozen state earns rho(x, u_0, x) at every step, u_0 being the goal action (the
cheapest; clipped to the action box), so

    V_abs(x) = rho(x, u_0, x) / (1 - gamma)                       where env.frozen(x),

and the fitted V elsewhere. Why: the data set holds optimal trajectories, which touch the ground
only at the goal, so a fitted V has never seen a crash far from it and extrapolates "on the ground
near the goal" as nearly as good as the goal itself (drone, docs/benchmarks.md sessions 4-7: RSPD's
plans dive and crash). The gradient on frozen states is the reward's, d/dx rho(x, u_0, x) /
(1 - gamma); the switch between the two is a discontinuity the plan optimiser sees through the
value only (the crash step of a plan is discrete).
"""
from __future__ import annotations

import numpy as np

from esrl.models.base import VModel
from esrl.registry import ConfigError


def absorbing_action(env) -> np.ndarray:
    """u_0 (m,): the action a frozen state is valued with, the goal action clipped to the action box."""
    return np.clip(np.asarray(env.goal_action, dtype=np.float64), env.action_low, env.action_high)


class AbsorbingV(VModel):
    """``model`` on the states the env can leave, the exact frozen value on the others.

    ``reward_gradients(X, U, Xn) -> (rho, d/dx, d/du, d/dx')`` is the deriver's reward model
    (:meth:`esrl.derivers.model_step.ModelStep.reward_gradients`)."""

    def __init__(self, model: VModel, env, reward_gradients, gamma: float, steps: float | None = None):
        """``steps``: count the frozen state's reward this many times instead of 1 / (1 - gamma)
        (an undiscounted rest of the episode; RSPDConfig.absorbing_steps)."""
        if steps is None and not (0.0 <= gamma < 1.0):
            raise ConfigError(f"gamma = {gamma} is invalid for the absorbing-state value "
                              f"rho / (1 - gamma): must be in [0, 1)")
        if steps is not None and not (np.isfinite(steps) and steps > 0):
            raise ConfigError(f"absorbing steps = {steps} is invalid: must be a finite number > 0")
        self.model = model
        self.env = env
        self._reward_gradients = reward_gradients
        self.scale = 1.0 / (1.0 - gamma) if steps is None else float(steps)
        self.u0 = absorbing_action(env)
        self.capabilities = model.capabilities
        self.actions = model.actions

    def _split(self, x):
        X = np.atleast_2d(np.asarray(x, dtype=np.float64))
        return X, np.asarray(self.env.frozen(X), dtype=bool).reshape(len(X))

    def _absorbed(self, X):
        U = np.broadcast_to(self.u0, (len(X), len(self.u0)))
        r, dx, _, dxn = self._reward_gradients(X, U, X)
        return r * self.scale, (dx + dxn) * self.scale

    def value(self, x):
        X, fz = self._split(x)
        v = np.asarray(self.model.value(X), dtype=np.float64).reshape(len(X)).copy()
        if fz.any():
            v[fz] = self._absorbed(X[fz])[0]
        return v

    def grad(self, x):
        return self.value_and_grad(x)[1]

    def value_and_grad(self, x):
        X, fz = self._split(x)
        vg = getattr(self.model, "value_and_grad", None)
        v, g = vg(X) if vg is not None else (self.model.value(X), self.model.grad(X))
        v = np.array(v, dtype=np.float64).reshape(len(X))
        g = np.array(g, dtype=np.float64).reshape(X.shape)
        if fz.any():
            v[fz], g[fz] = self._absorbed(X[fz])
        return v, g

    def __getattr__(self, name):  # everything else (symbolic form, horizon, ...) is the model's
        if name == "model":
            raise AttributeError(name)
        return getattr(self.model, name)
