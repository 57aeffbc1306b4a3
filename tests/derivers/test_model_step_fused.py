"""The fused one-period prediction functions of ModelStep (esrl.derivers.model_step._Fused) and
their compiler (esrl.envs.symbolic.compile_stacked): selection rule, agreement with the stage-wise
path, Jacobians against central differences, hand-computed values."""
import numpy as np
import pytest
import sympy

import esrl
from esrl.derivers.model_step import ModelStep
from esrl.envs.symbolic import compile_stacked


def _states(env, k, seed):
    X = env.sample_initial_states(k, seed)
    U = np.random.default_rng(seed).uniform(env.action_low, env.action_high, size=(k, env.n_actions))
    return X, U


@pytest.mark.parametrize("name,kw,method,fused", [
    ("pendulum", {}, "rk4", True),
    ("pendulum", {}, "euler", False), ("magman", {"n_coils": 3}, "euler", False),  # Euler: stage-wise by default
    ("magman", {"n_coils": 3}, "rk4", False),  # 124 operations > FUSED_MAX_OPS
    ("double_pendulum", {}, "rk4", False), ("drone", {}, "euler", False),  # 12 states > FUSED_MAX_STATES
])
def test_selection_rule(name, kw, method, fused):
    env = esrl.make("env", name, **kw)
    assert (ModelStep(env, method)._fused is not None) == fused
    assert ModelStep(env, method, fused=False)._fused is None
    with pytest.raises(ValueError, match="fused = 'yes' is invalid"):
        ModelStep(env, method, fused="yes")
    if name in ("pendulum", "magman") and (fused or method == "euler"):  # forced on (quick to compile here)
        assert ModelStep(env, method, fused=True)._fused is not None


@pytest.mark.parametrize("name,kw,method", [
    ("pendulum", {}, "rk4"), ("pendulum", {}, "euler"), ("pendulum", {"substeps": 2}, "rk4"),
    ("pendulum", {"substeps": 2}, "euler"), ("magman", {"n_coils": 3}, "euler"), ("magman", {"n_coils": 3}, "rk4"),
])
def test_fused_equals_stage_wise(name, kw, method):
    env = esrl.make("env", name, **kw)
    fast, ref = ModelStep(env, method, fused=True), ModelStep(env, method, fused=False)
    X, U = _states(env, 40, 3)
    if name == "pendulum":
        X[:5, 0] = np.pi - 1e-3  # next states across the wrap at +pi
        X[:5, 1] = 5.0
    a, b = fast.step_jac(X, U), ref.step_jac(X, U)
    assert a[0].shape == b[0].shape and a[1].shape == b[1].shape and a[2].shape == b[2].shape
    for p, q in zip(a, b):
        np.testing.assert_allclose(p, q, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(fast.step(X, U), ref.step(X, U), rtol=1e-12, atol=1e-12)
    if name == "pendulum":  # its value and value+Jacobian functions share every operation
        np.testing.assert_array_equal(fast.step(X, U), a[0])
    else:  # (the cse of the larger list may group terms otherwise)
        np.testing.assert_allclose(fast.step(X, U), a[0], rtol=1e-14, atol=1e-15)
    # the angle is wrapped into [-pi, pi) like env.step
    if name == "pendulum":
        assert np.all(a[0][:, 0] >= -np.pi) and np.all(a[0][:, 0] < np.pi)
        assert np.any(a[0][:5, 0] < 0)


@pytest.mark.parametrize("method", ["rk4", "euler"])
def test_fused_jacobians_vs_central_differences(method):
    env = esrl.make("env", "pendulum", substeps=2)
    ms = ModelStep(env, method, fused=True)
    X, U = _states(env, 12, 5)
    X[:, 0] = np.clip(X[:, 0], -2.5, 2.5)  # away from the wrap's jump
    _, Jx, Ju = ms.step_jac(X, U)
    for j, (Z, J) in enumerate(((X, Jx), (U, Ju))):
        for c in range(Z.shape[1]):
            e = 1e-6
            Zp, Zm = Z.copy(), Z.copy()
            Zp[:, c] += e
            Zm[:, c] -= e
            fp = ms.step(Zp, U) if j == 0 else ms.step(X, Zp)
            fm = ms.step(Zm, U) if j == 0 else ms.step(X, Zm)
            np.testing.assert_allclose(J[:, :, c], (fp - fm) / (2 * e), rtol=1e-7, atol=1e-8)


def test_fused_pendulum_euler_hand_values():
    """x' = (a + dt a', a' + dt (m g l sin a - (b + K^2/R) a' + K/R u) / J), the Jacobians by hand."""
    env = esrl.make("env", "pendulum")
    c, dt = env.config, env.dt
    ms = ModelStep(env, "euler", fused=True)
    X = np.array([[0.3, -1.2], [-2.0, 4.0]])
    U = np.array([[1.5], [-0.7]])
    xn, Jx, Ju = ms.step_jac(X, U)
    acc = (c.m * c.g * c.l * np.sin(X[:, 0]) - (c.b + c.K ** 2 / c.R) * X[:, 1] + c.K / c.R * U[:, 0]) / c.J
    np.testing.assert_allclose(xn, np.stack([X[:, 0] + dt * X[:, 1], X[:, 1] + dt * acc], axis=1), rtol=1e-14)
    jx = np.zeros((2, 2, 2))
    jx[:, 0, 0] = 1.0
    jx[:, 0, 1] = dt
    jx[:, 1, 0] = dt * c.m * c.g * c.l * np.cos(X[:, 0]) / c.J
    jx[:, 1, 1] = 1.0 - dt * (c.b + c.K ** 2 / c.R) / c.J
    np.testing.assert_allclose(Jx, jx, rtol=1e-13)
    np.testing.assert_allclose(Ju, np.tile([[[0.0], [dt * c.K / (c.R * c.J)]]], (2, 1, 1)), rtol=1e-13)


def test_compile_stacked_hand_values():
    x, y = sympy.symbols("x y", real=True)
    f = compile_stacked([x, y], [1 + 2 * x + 3 * y, x * y, sympy.Float(5.0), 2 * sympy.sin(x) + x * y, 0])
    xs, ys = np.array([0.5, -1.0, 2.0]), np.array([3.0, 0.25, -4.0])
    out = f(xs, ys)
    assert out.shape == (5, 3)
    np.testing.assert_allclose(out[0], [1 + 1.0 + 9.0, 1 - 2.0 + 0.75, 1 + 4.0 - 12.0], rtol=1e-15)
    np.testing.assert_allclose(out[1], [1.5, -0.25, -8.0], rtol=1e-15)
    np.testing.assert_array_equal(out[2], 5.0)
    np.testing.assert_allclose(out[3], 2 * np.sin(xs) + xs * ys, rtol=1e-15)
    np.testing.assert_array_equal(out[4], 0.0)
    # only constants: broadcast to the batch
    g = compile_stacked([x], [sympy.Float(2.5), -1])
    np.testing.assert_array_equal(g(np.zeros(4)), [[2.5] * 4, [-1.0] * 4])
    # argument names that look like the generated temporaries do not clash
    t0 = sympy.Symbol("_t0", real=True)
    h = compile_stacked([t0, x], [sympy.sin(t0) * x + sympy.sin(t0), t0])
    np.testing.assert_allclose(h(np.array([1.0]), np.array([2.0])), [[3 * np.sin(1.0)], [1.0]], rtol=1e-15)
    with pytest.raises(ValueError, match="distinct identifier"):
        compile_stacked([x, sympy.Symbol("x", real=True)], [x])


def test_compile_stacked_non_finite_terms_stay_in_their_outputs():
    x, y = sympy.symbols("x y", real=True)
    f = compile_stacked([x, y], [2 * x + 1, 1 / y, x * y + 3 * x])
    with np.errstate(divide="ignore", invalid="ignore"):
        out = f(np.array([1.0, 2.0]), np.array([0.0, 4.0]))
    np.testing.assert_allclose(out[0], [3.0, 5.0], rtol=1e-15)
    assert out[1, 0] == np.inf and out[1, 1] == 0.25
    np.testing.assert_allclose(out[2], [3.0, 14.0], rtol=1e-15)
