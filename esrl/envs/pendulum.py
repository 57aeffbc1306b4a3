"""1-DOF pendulum swing-up (thesis Appendix A.1).

    alpha'' = 1/J * [ m g l sin(alpha) - b alpha' - K^2/R alpha' + K/R u ]        (A.1)

State [alpha, alpha'], alpha = 0 points up and wraps into [-pi, pi); action u in [-2, 2] V.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from esrl.envs.base import Env, EnvConfig, check_nonnegative, check_positive
from esrl.envs.rewards import RewardConfig
from esrl.registry import register


@dataclass
class PendulumConfig(EnvConfig):
    name: str = "pendulum"  # the plugin name (declared here so the config class is picklable)
    dt: float = 0.01  # Table 2.1 (chapters 4-5 use 0.02)
    J: float = 1.91e-4  # inertia [kg m^2]
    m: float = 0.055  # mass [kg]
    g: float = 9.81  # gravity [m/s^2]
    l: float = 0.042  # length to the centre of mass [m]
    b: float = 3e-6  # viscous damping [Nms/rad]
    K: float = 0.0536  # motor torque constant [Nm/A]
    R: float = 9.5  # motor resistance [Ohm]
    # (2.7): rho = -|x_des - x|^T [5, 1] - |u_des - u|
    reward: RewardConfig = field(default_factory=lambda: RewardConfig(name="abs", on="state", q=[5.0, 1.0], r=[1.0]))

    def __post_init__(self) -> None:
        super().__post_init__()
        check_positive(self, "J", "m", "l", "R")
        check_nonnegative(self, "g", "b", "K")


@register("env", "pendulum", config=PendulumConfig)
class Pendulum(Env):
    Config = PendulumConfig
    state_names = ("alpha", "alpha_dot")
    action_names = ("u",)
    wrap_dims = (0,)
    position_dims = (0,)
    default_state_low = (-np.pi, -30.0)
    default_state_high = (np.pi, 30.0)
    default_action_low = (-2.0,)
    default_action_high = (2.0,)
    default_goal = (0.0, 0.0)

    def __init__(self, config: PendulumConfig):
        super().__init__(config)
        c = config
        self._a = c.m * c.g * c.l / c.J  # gravity term
        self._d = (c.b + c.K**2 / c.R) / c.J  # damping (friction + back-EMF)
        self._k = c.K / (c.R * c.J)  # input gain

    def dynamics_t(self, xt, ut):
        out = np.empty((2,) + np.shape(xt)[1:])
        out[0] = xt[1]
        acc = out[1]
        np.sin(xt[0], out=acc)
        acc *= self._a
        acc -= self._d * xt[1]
        acc += self._k * ut[0]
        return out

    def scalar_dynamics(self):
        """``dynamics_t`` on scalars, the same operations in the same order (see Env)."""
        return _pendulum_scalar, (self._a, self._d, self._k)

    def symbolic_dynamics(self, x, u):
        import sympy

        c = self.config
        F = sympy.Float
        alpha, alpha_dot = x[0], x[1]
        acc = (F(c.m) * F(c.g) * F(c.l) * sympy.sin(alpha) - F(c.b) * alpha_dot
               - F(c.K) ** 2 / F(c.R) * alpha_dot + F(c.K) / F(c.R) * u[0]) / F(c.J)
        return sympy.Matrix([alpha_dot, acc])

    def energy(self, x: np.ndarray) -> np.ndarray:
        """Mechanical energy 1/2 J alpha'^2 + m g l cos(alpha) (conserved for b = K = 0, u = 0)."""
        c = self.config
        x = np.atleast_2d(x)
        return 0.5 * c.J * x[:, 1] ** 2 + c.m * c.g * c.l * np.cos(x[:, 0])


def _pendulum_scalar(a, d, k, x0, x1, u0):
    """Pendulum.dynamics_t of one state: (alpha', sin(alpha) a - d alpha' + k u)."""
    return x1, (np.sin(x0) * a - d * x1) + k * u0
