"""The compiled plan rollout of RSPD (esrl.derivers.compiled_rollout) against the numpy path:
states, adjoint products, whole objective and gradient (with every option of the objective),
and central differences; the kernel option's errors."""
import numpy as np
import pytest

import esrl
from esrl import ConfigError
from esrl.derivers import compiled_rollout
from esrl.derivers.box_penalty import BoxPenalty
from esrl.derivers.model_step import ModelStep
from esrl.derivers.rspd import plan_rollout, plan_value, plan_value_and_grad
from quadratic_v import QuadV
from test_rspd import PENDULUM_CH5, central_differences

pytest.importorskip("numba")


def _env(name, **kw):
    if name == "pendulum":
        env = esrl.make("env", "pendulum", reward=PENDULUM_CH5, **kw)
        return env, QuadV(np.diag([5.0, 0.1]), env.goal, wrap=[0])
    env = esrl.make("env", "drone", **kw)
    return env, QuadV(np.diag([10.0, 10.0, 10.0] + [1.0] * 9), env.goal)


def _pair(env, method):
    """(numpy ModelStep, compiled ModelStep) of the same model."""
    ms_np, ms_c = ModelStep(env, method), ModelStep(env, method)
    ms_c.rollout_kernel = compiled_rollout.build(ms_c)
    assert ms_c.rollout_kernel is not None
    return ms_np, ms_c


def _plans(env, N, H, seed):
    rng = np.random.default_rng(seed)
    X0 = env.sample_initial_states(N, seed)
    P = rng.uniform(env.action_low, env.action_high, size=(N, H, env.n_actions))
    L = rng.integers(1, H + 1, N)
    L[0] = H
    return X0, P, L


@pytest.mark.parametrize("name,kw", [("drone", {}), ("drone", {"substeps": 2}), ("pendulum", {}),
                                     ("pendulum", {"substeps": 3})])
@pytest.mark.parametrize("method", ["euler", "rk4"])
def test_rollout_and_adjoint_products_match_numpy(name, kw, method):
    env, _ = _env(name, **kw)
    ms_np, ms_c = _pair(env, method)
    X0, P, L = _plans(env, 20, 9, 3)
    xs0, j0 = plan_rollout(ms_np, X0, P, L, True)
    xs1, j1 = plan_rollout(ms_c, X0, P, L, True)
    np.testing.assert_allclose(xs1, xs0, rtol=1e-12, atol=1e-12)
    lam = np.random.default_rng(1).normal(size=X0.shape)
    for k in range(9):
        g0, l0 = j0.vjp(k, lam)
        g1, l1 = j1.vjp(k, lam)
        np.testing.assert_allclose(g1, g0, rtol=1e-11, atol=1e-12 * np.abs(g0).max())
        np.testing.assert_allclose(l1, l0, rtol=1e-11, atol=1e-12 * np.abs(l0).max())
        assert np.all(g1[L <= k] == 0) and np.all(l1[L <= k] == 0)  # steps beyond a plan's length
    xs2, none = plan_rollout(ms_c, X0, P, L, False)
    assert none is None and np.array_equal(xs2, xs1)


def test_wrapped_angles_are_wrapped():
    env, _ = _env("pendulum")
    _, ms_c = _pair(env, "rk4")
    X0 = np.array([[np.pi - 1e-3, 8.0]])  # turns past pi within a step
    xs, _ = plan_rollout(ms_c, X0, np.full((1, 3, 1), 2.0), np.array([3]), False)
    assert np.all(xs[:, 0, 0] >= -np.pi) and np.all(xs[:, 0, 0] < np.pi)
    np.testing.assert_allclose(xs[1:, 0], np.stack([ms_c.step(x[None], np.array([[2.0]]))[0] for x in xs[:-1, 0]]),
                               rtol=1e-12)


@pytest.mark.parametrize("method", ["euler", "rk4"])
@pytest.mark.parametrize("pw,pen,absorbing", [(0.0, False, False), (0.3, False, False), (1.0, True, False),
                                              (0.05, True, True)])
def test_objective_and_gradient_match_numpy_on_the_drone(method, pw, pen, absorbing):
    from esrl.models.absorbing import AbsorbingV

    env, V = _env("drone")
    ms_np, ms_c = _pair(env, method)
    X0, P, L = _plans(env, 12, 16, 5)
    X0[:, 2] = np.linspace(0.05, 1.5, 12)  # some plans reach the ground (absorbing)
    penalty = BoxPenalty(env.state_low, env.state_high, [2, 3, 4, 5], 1e4) if pen else None
    frozen = env.frozen if absorbing else None
    model = AbsorbingV(V, env, ms_np.reward_gradients, 0.97) if absorbing else V
    J0, G0 = plan_value_and_grad(ms_np, model, 0.97, X0, P, L, pw, penalty, frozen)
    J1, G1 = plan_value_and_grad(ms_c, model, 0.97, X0, P, L, pw, penalty, frozen)
    np.testing.assert_allclose(J1, J0, rtol=1e-12)
    np.testing.assert_allclose(G1, G0, rtol=1e-9, atol=1e-11 * np.abs(G0).max())
    np.testing.assert_allclose(plan_value(ms_c, model, 0.97, X0, P, L, pw, penalty, frozen), J1, rtol=1e-12)


def test_compiled_gradient_vs_central_differences():
    env, V = _env("drone")
    _, ms_c = _pair(env, "rk4")
    X0 = env.sample_initial_states(3, 1)
    X0[:, 2], X0[:, 3:6] = 1.0, 0.3 * X0[:, 3:6]
    lo, hi = env.action_low, env.action_high
    P = np.random.default_rng(0).uniform(lo + 0.1 * (hi - lo), hi - 0.1 * (hi - lo), size=(3, 5, 4))
    L = np.array([5, 3, 1])
    J, G = plan_value_and_grad(ms_c, V, 0.97, X0, P, L, 0.3)
    Gfd = central_differences(lambda Q: plan_value(ms_c, V, 0.97, X0, Q, L, 0.3), P, lo, hi, 1e-5)
    assert np.all(G[1, 3:] == 0) and np.all(G[2, 1:] == 0)
    np.testing.assert_allclose(G, Gfd, rtol=1e-5, atol=1e-5 * np.abs(Gfd).max())


def test_rspd_kernels_give_the_same_closed_loop():
    env, V = _env("drone")
    X = env.sample_initial_states(4, 2)
    X[:, 2] = 1.0
    runs = {}
    for kernel in ("numpy", "auto"):
        d = esrl.make("deriver", "rspd", horizon=6, iterations=10, model="rk4", kernel=kernel, path_weight=0.1,
                      gamma=0.97)
        d.bind(env, V)
        assert (d.ms.rollout_kernel is None) == (kernel == "numpy")
        d.reset(X)
        x, us = X.copy(), []
        for _ in range(4):
            u = d.act(x)
            us.append(u)
            x = env.step(x, u)
        runs[kernel] = np.array(us)
    np.testing.assert_allclose(runs["auto"], runs["numpy"], rtol=1e-7, atol=1e-9)


def test_kernel_option_is_checked():
    with pytest.raises(ConfigError, match="kernel = 'fast' is invalid; valid: auto, numba, numpy"):
        esrl.make("deriver", "rspd", kernel="fast")
