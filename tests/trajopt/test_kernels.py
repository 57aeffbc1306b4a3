"""The compiled (numba) per-step kernels of esrl.trajopt against the numpy passes: bit for bit."""
from types import SimpleNamespace

import numpy as np
import pytest

import esrl
from esrl.registry import ConfigError
from esrl.trajopt import SolverConfig, TrajOptConfig, optimize, solve
from esrl.trajopt import kernels
from esrl.trajopt.ilqr import _backward, _forward
from esrl.trajopt.problem import Problem
from esrl.trajopt.starts import initial_guesses

numba = pytest.importorskip("numba")  # a dependency of esrl (pyproject.toml)

CH5 = dict(name="pseudo_huber", on="state", q=[100.0, 1.0], r=[0.1], scale=1.0, cos_dims=[0])
NUMBA, NUMPY = SolverConfig(kernel="numba"), SolverConfig(kernel="numpy")


def _psd(rng, *shape):
    A = rng.normal(size=shape + (shape[-1],))
    return A @ np.swapaxes(A, -1, -2) + 0.1 * np.eye(shape[-1])


def _assert_same(a, b):
    for x, y in zip(a, b):
        np.testing.assert_array_equal(x, y)


@pytest.mark.parametrize("n", [1, 2, 3, 5])
def test_backward_kernel_is_bit_identical_to_numpy(n):
    rng = np.random.default_rng(n)
    B, N, m = 6, 9, 1
    H = _psd(rng, B, N, n + m)
    D = SimpleNamespace(A=np.eye(n) + 0.2 * rng.normal(size=(B, N, n, n)), Bu=rng.normal(size=(B, N, n, m)),
                        cx=rng.normal(size=(B, N, n)), cu=5 * rng.normal(size=(B, N, m)),
                        cxx=H[:, :, :n, :n], cuu=H[:, :, n:, n:], cux=H[:, :, n:, :n])
    p = SimpleNamespace(n=n, u_low=-0.2 * np.ones(m), u_high=0.2 * np.ones(m))
    U = rng.uniform(-0.15, 0.15, (B, N, m))
    phi_x, phi_xx = 3 * rng.normal(size=(B, n)), _psd(rng, B, n)
    for mu in (np.zeros(B), np.array([0.0, 0.3, 2.0, 0.0, 1e-4, 10.0])):
        a = _backward(p, D, U, phi_x, phi_xx, mu, np.zeros((B, N, m)), NUMPY)
        b = _backward(p, D, U, phi_x, phi_xx, mu, np.zeros((B, N, m)), NUMBA)
        k = a[0]
        assert np.abs(k).max() > 1e-3
        # some controls clamped (zero gain there), some free
        clamped = (np.isclose(U + k, 0.2) | np.isclose(U + k, -0.2))[..., 0]
        assert clamped.any() and (~clamped).any()
        _assert_same(a, b)


def test_backward_kernel_propagates_nan_like_numpy():
    rng = np.random.default_rng(7)
    B, N, n, m = 3, 4, 2, 1
    H = _psd(rng, B, N, n + m)
    D = SimpleNamespace(A=np.eye(n) + 0.1 * rng.normal(size=(B, N, n, n)), Bu=rng.normal(size=(B, N, n, m)),
                        cx=rng.normal(size=(B, N, n)), cu=rng.normal(size=(B, N, m)),
                        cxx=H[:, :, :n, :n], cuu=H[:, :, n:, n:].copy(), cux=H[:, :, n:, :n])
    D.cuu[1, 2] = np.nan
    D.cuu[2, 1] = -5.0  # Q_uu below the 1e-12 floor
    p = SimpleNamespace(n=n, u_low=-np.ones(m), u_high=np.ones(m))
    U = np.zeros((B, N, m))
    args = (p, D, U, rng.normal(size=(B, n)), _psd(rng, B, n), np.zeros(B), np.zeros((B, N, m)))
    with np.errstate(invalid="ignore"):
        a, b = _backward(*args, NUMPY), _backward(*args, NUMBA)
    assert np.isnan(a[0][1]).any() and np.isfinite(a[0][0]).all()
    for x, y in zip(a, b):
        np.testing.assert_array_equal(x, y)  # NaN where numpy has NaN


def pendulum():
    return esrl.make("env", "pendulum", dt=0.02, reward=CH5)


def test_compiled_step_and_forward_kernel_are_bit_identical():
    env = pendulum()
    p = Problem(env, 25)
    fk = kernels.forward_kernel(p)
    if fk is None:  # pragma: no cover - depends on the machine's libm against numpy's ufuncs
        pytest.skip("numpy's sin differs from the C library's here: the numpy forward pass runs")
    rng = np.random.default_rng(3)
    B, N = 4, p.N
    x0 = rng.uniform([-np.pi, -8.0], [np.pi, 8.0], (B, 2))
    U = rng.uniform(-2.5, 2.5, (B, N, 1))
    X = p.rollout(x0, np.clip(U, -2, 2))
    kff = rng.normal(size=(B, N, 1))
    K = 2.0 * rng.normal(size=(B, N, 1, 2))
    x0p = x0 + 0.05 * rng.normal(size=x0.shape)  # dx != 0 from the first step
    alphas = SolverConfig().alphas
    for live in (None, np.arange(N)[None, :] < np.array([25, 3, 17, 1])[:, None]):
        a = _forward(p, x0p, X, U, kff, K, alphas, live, "numpy")
        b = _forward(p, x0p, X, U, kff, K, alphas, live, "numba")
        assert np.abs(a[1]).max() == 2.0  # clipped controls occur
        _assert_same(a, b)


def test_solve_and_optimize_identical_with_either_kernel():
    env = pendulum()
    p = Problem(env, 40)
    rng = np.random.default_rng(0)
    x0 = np.array([[np.pi, 0.0], [1.0, -3.0], [-2.0, 5.0]])
    U0 = np.concatenate([initial_guesses(env, 40, 2, ["zero", "bang"], rng, problem=p, x0=x) for x in x0])
    X0 = np.repeat(x0, 2, axis=0)
    hz = np.array([40, 40, 33, 40, 25, 40])
    for horizons in (None, hz):
        a = solve(p, X0, U0, NUMPY, horizons=horizons)
        b = solve(p, X0, U0, NUMBA, horizons=horizons)
        for f in ("X", "U", "cost", "status", "iterations", "outer", "K"):
            np.testing.assert_array_equal(getattr(a, f), getattr(b, f))
        assert a.iterations.max() > 5
    # the whole multi-start / continuation / verification (the data-sampling path, search=True)
    states = np.array([[np.pi, 0.0], [0.5, 2.0]])
    ta = optimize(env, states, TrajOptConfig(horizon_max=60, n_starts=3, solver=NUMPY), np.random.default_rng(1))
    tb = optimize(env, states, TrajOptConfig(horizon_max=60, n_starts=3, solver=NUMBA), np.random.default_rng(1))
    for s, t in zip(ta, tb):
        assert s.ok and t.ok and s.horizon == t.horizon
        np.testing.assert_array_equal(s.actions, t.actions)
        np.testing.assert_array_equal(s.states, t.states)


def test_kernel_config_and_fallbacks():
    with pytest.raises(ConfigError, match="solver.kernel = 'fast' is invalid; valid: auto, numba, numpy"):
        SolverConfig(kernel="fast")
    assert kernels.use_numba("auto") and kernels.use_numba("numba") and not kernels.use_numba("numpy")
    assert kernels._scalar_source(len, "f") is None  # not sympy's generated code: no compiled step
    # a problem without the fused sympy step (the magman: post_step rail stops) keeps numpy
    mag = Problem(esrl.make("env", "magman"), 5)
    assert kernels.forward_kernel(mag) is None
    assert all(k is None for k, _ in mag.row_kernels().values())  # auto: no derivative kernels either


def numpy_pow_is_libm() -> bool:
    """Whether numpy's float64 ``power`` rounds as the C library's ``pow`` (numba's) does. Not on
    every machine: where numpy dispatches to its own SIMD pow (AVX-512), a compiled kernel that
    calls pow cannot reproduce numpy bit for bit, so esrl must fall back to the numpy passes."""
    import math

    x = np.random.default_rng(3).uniform(0.01, 50.0, 2048)
    return all(np.array_equal(np.power(x, e), np.array([math.pow(v, e) for v in x])) for e in (3.0, -1.5, 0.7))


def test_scalar_translation_evaluates_powers_as_numpy():
    import sympy

    x, y = sympy.symbols("x y", real=True)
    exprs = [x**2, x**3, x**4, 1 / x, x**-2, sympy.sqrt(x), x**sympy.Rational(3, 2), x**y, (x + 1)**-1.0,
             sympy.sin(x) * y**2 - 3, sympy.Integer(2), y / (sympy.sqrt(x**2 + 1) + 1)]
    f = sympy.lambdify([x, y], exprs, modules="numpy", cse=True)
    src = kernels._scalar_source(f, "g")
    assert "**" not in src and "return (" in src
    rng = np.random.default_rng(5)
    pts = np.ascontiguousarray(np.stack([rng.uniform(0.01, 50.0, 4000), rng.uniform(-3.0, 3.0, 4000)]))
    # numpy's fast powers (x**2 as x * x, x**-1 as 1 / x, sqrt) compile bit-identically everywhere
    fast = [x**2, 1 / x, sympy.sqrt(x), (x + 1)**-1.0, sympy.sin(x) * y**2 - 3, y / (sympy.sqrt(x**2 + 1) + 1)]
    assert kernels.row_kernel(sympy.lambdify([x, y], fast, modules="numpy", cse=True), 2, pts[:, :64]) is not None
    k = kernels.row_kernel(f, 2, pts[:, :64])
    if not numpy_pow_is_libm():  # the general powers x**3, x**y differ: the numpy code is kept
        assert k is None
        return
    assert k is not None  # bit-identical on the check points
    out = np.full((len(exprs) + 2, pts.shape[1]), -7.0)
    idx = np.arange(2, len(exprs) + 2)  # written by index: rows 0, 1 untouched
    k(pts, out, idx)
    assert np.all(out[:2] == -7.0)
    for i, r in enumerate(f(*pts)):
        np.testing.assert_array_equal(out[2 + i], np.broadcast_to(r, pts.shape[1]))  # 4000 points, bit for bit


def test_compiled_derivatives_are_bit_identical():
    env = pendulum()
    rng = np.random.default_rng(11)
    B, N = 5, 12
    X = rng.uniform([-4.0, -30.0], [4.0, 30.0], (B, N + 1, 2))
    U = rng.uniform(-2.0, 2.0, (B, N, 1))
    pa, pb = Problem(env, N, kernel="numpy"), Problem(env, N, kernel="numba")
    compiled = {name: k is not None for name, (k, _) in pb.row_kernels().items()}
    # the RK4 Jacobians have no general power; the pseudo-Huber reward's derivatives do (x**-1.5)
    assert compiled["jac"] and (all(compiled.values()) == numpy_pow_is_libm())
    assert all(k is None for k, _ in pa.row_kernels().values())
    da, db = pa.derivatives(X, U), pb.derivatives(X, U)
    for f in ("A", "Bu", "c", "cx", "cu", "cxx", "cuu", "cux"):
        np.testing.assert_array_equal(getattr(da, f), getattr(db, f))
    assert np.abs(da.cxx).max() > 1 and np.abs(da.A[..., 0, 1]).max() > 0.01


def test_compiled_rollouts_are_bit_identical():
    from esrl.trajopt.ilqr import _rollout
    from esrl.trajopt.starts import lqr_rollouts

    env = pendulum()
    pa, pb = Problem(env, 30, kernel="numpy"), Problem(env, 30, kernel="numba")
    assert pa.rollout_kernel() is None and pb.rollout_kernel() is not None
    rng = np.random.default_rng(21)
    x0 = rng.uniform([-3.5, -25.0], [3.5, 25.0], (7, 2))
    U = rng.uniform(-2.0, 2.0, (7, 30, 1))
    np.testing.assert_array_equal(pa.rollout(x0, U), pb.rollout(x0, U))
    live = np.arange(30)[None, :] < np.array([30, 1, 5, 29, 30, 12, 2])[:, None]
    np.testing.assert_array_equal(_rollout(pa, x0, U, live), _rollout(pb, x0, U, live))
    # goal-LQR continuations of given controls of every length (wrapped angle in the feedback)
    Us = [U[j, :L] for j, L in enumerate([0, 3, 30, 17, 1, 0, 29])]
    a = lqr_rollouts(env, pa, x0, 30, Us)
    b = lqr_rollouts(env, pb, x0, 30, Us)
    np.testing.assert_array_equal(a, b)
    assert np.abs(a).max() == 2.0 and np.any((np.abs(a) < 1.9) & (np.abs(a) > 1e-3))  # clipped and unclipped feedback
    # an env without scalar dynamics keeps the numpy loops
    assert Problem(esrl.make("env", "magman"), 5, kernel="numba").rollout_kernel() is None


def test_compiled_code_shared_by_envs_of_one_configuration():
    a, b = Problem(pendulum(), 10), Problem(pendulum(), 10)
    assert a.env is not b.env and a._fused is not b._fused  # separate sympy functions
    assert kernels.forward_kernel(a) is kernels.forward_kernel(b)  # one compilation
    ra, rb = a.row_kernels(), b.row_kernels()
    assert all(ra[k][0] is rb[k][0] for k in ra)
    other = Problem(esrl.make("env", "pendulum", dt=0.01, reward=CH5), 10)  # other constants
    assert kernels.forward_kernel(other) is not None and kernels.forward_kernel(other) is not kernels.forward_kernel(a)
