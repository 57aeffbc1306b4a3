"""QSPD (thesis 2.2.5, Algorithm 3), its batched bounded quasi-Newton optimiser and the model step."""
from dataclasses import dataclass, field

import numpy as np
import pytest
import sympy

import esrl
from esrl import ConfigError
from esrl.derivers.model_step import ModelStep
from esrl.derivers.qspd import coarse_actions, maximize_box, rhs_value, rhs_value_and_grad
from esrl.envs.base import Env, EnvConfig
from esrl.envs.rewards import RewardConfig
from quadratic_v import QuadV, ValueOnlyV


@dataclass
class LinConfig(EnvConfig):
    dt: float = 0.1
    n: int = 1
    # rho = -rw * sum u^2 (quadratic action cost only)
    reward: RewardConfig = field(default_factory=lambda: RewardConfig(name="quadratic", on="state", q=[0.0],
                                                                      r=[0.5]))


class LinEnv(Env):
    """xdot = Bmat u: Euler and RK4 steps coincide, x' = x + dt Bmat u."""

    Config = LinConfig

    def __init__(self, config, Bmat):
        self.Bmat = np.atleast_2d(np.asarray(Bmat, float))
        n, m = self.Bmat.shape
        self.state_names = tuple(f"x{i}" for i in range(n))
        self.action_names = tuple(f"u{i}" for i in range(m))
        self.default_state_low, self.default_state_high = (-10.0,) * n, (10.0,) * n
        self.default_action_low, self.default_action_high = (-1.0,) * m, (1.0,) * m
        self.default_goal = (0.0,) * n
        super().__init__(config)

    def dynamics(self, x, u):
        return np.atleast_2d(u) @ self.Bmat.T

    def symbolic_dynamics(self, x, u):
        return sympy.Matrix(self.Bmat.tolist()) * sympy.Matrix(u)


def qspd(env, V, **kw):
    d = esrl.make("deriver", "qspd", **kw)
    d.check_env(env)
    d.bind(env, V)
    return d


@pytest.mark.parametrize("x", [0.0, 0.7, -1.9, 40.0, -55.0])
def test_linear_1d_closed_form_including_clipped(x):
    """R(u) = -rw u^2 - gamma w (x + dt u - g)^2, concave: u* = clip(-gamma w dt (x - g) / (rw + gamma w dt^2))."""
    rw, w, g, gamma, dt = 0.5, 3.0, 0.4, 0.9, 0.1
    env = LinEnv(LinConfig(dt=dt, reward=RewardConfig(name="quadratic", on="state", q=[0.0], r=[rw])), [[1.0]])
    d = qspd(env, QuadV([[w]], [g]), gamma=gamma)
    X = np.array([[x]])
    u_star = np.clip(-gamma * w * dt * (x - g) / (rw + gamma * w * dt ** 2), -1.0, 1.0)
    u = d.act(X)
    np.testing.assert_allclose(u[0, 0], u_star, atol=1e-8)
    if abs(x) > 30:
        assert u[0, 0] in (-1.0, 1.0)  # clipped exactly at the bound
    # the value reported is R at that action
    np.testing.assert_allclose(d.last_info["value"], rhs_value(d.ms, d.model, gamma, X, u), rtol=1e-12)


def test_linear_2d_concave_box_qp_matches_scipy():
    from scipy.optimize import minimize

    Bm = np.array([[1.0, 0.5], [0.2, 1.0], [0.0, 0.3]])
    env = LinEnv(LinConfig(dt=0.5, reward=RewardConfig(name="quadratic", on="state", q=[0.0] * 3, r=[0.2, 0.1])), Bm)
    W = np.array([[2.0, 0.3, 0.0], [0.3, 1.0, 0.1], [0.0, 0.1, 0.5]])
    V = QuadV(W, [0.5, -0.2, 0.1])
    d = qspd(env, V, gamma=0.95)
    X = np.array([[3.0, -2.0, 1.0], [0.1, 0.2, 0.0], [-4.0, 0.0, 2.0]])
    U = d.act(X)
    for k in range(len(X)):
        def f(u):
            val, g = d.objective(X[k:k + 1], u[None])
            return -val[0], -g[0]
        ref = minimize(f, np.zeros(2), jac=True, method="L-BFGS-B", bounds=[(-1, 1)] * 2,
                       options={"ftol": 1e-15, "gtol": 1e-12})
        np.testing.assert_allclose(U[k], ref.x, atol=1e-6)
        assert -f(U[k])[0] >= -ref.fun - 1e-10


@pytest.mark.parametrize("name,kw,method", [("pendulum", {}, "euler"), ("pendulum", {}, "rk4"),
                                            ("magman", {"n_coils": 3}, "euler"), ("drone", {}, "rk4")])
def test_gradient_of_R_vs_finite_differences(name, kw, method):
    env = esrl.make("env", name, **kw)
    n, m = env.n_states, env.n_actions
    V = QuadV(np.diag(np.linspace(1.0, 2.0, n)), env.goal, wrap=list(np.flatnonzero(env.wrap_mask)) or None)
    ms = ModelStep(env, method)
    rng = np.random.default_rng(0)
    X = env.sample_initial_states(6, 1)
    if name == "drone":
        X[:, 2] = 1.0
        X[:, 3:6] *= 0.3
    lo, hi = env.action_low, env.action_high
    U = rng.uniform(lo + 0.1 * (hi - lo), hi - 0.1 * (hi - lo), size=(6, m))
    if name == "pendulum":  # keep away from the abs reward's kink at u = 0
        U = np.where(np.abs(U) < 0.2, 0.5, U)
    R, G = rhs_value_and_grad(ms, V, 0.97, X, U)
    np.testing.assert_allclose(R, rhs_value(ms, V, 0.97, X, U), rtol=1e-12)
    Gfd = np.zeros_like(G)
    for j in range(m):
        e = 1e-6 * (hi[j] - lo[j])
        Up, Um = U.copy(), U.copy()
        Up[:, j] += e
        Um[:, j] -= e
        Gfd[:, j] = (rhs_value(ms, V, 0.97, X, Up) - rhs_value(ms, V, 0.97, X, Um)) / (2 * e)
    np.testing.assert_allclose(G, Gfd, rtol=1e-5, atol=1e-6 * np.abs(Gfd).max())


def test_euler_and_rk4_model_selection():
    env = esrl.make("env", "pendulum")
    X = env.sample_initial_states(10, 2)
    U = np.random.default_rng(3).uniform(-2, 2, size=(10, 1))
    eu, rk = ModelStep(env, "euler"), ModelStep(env, "rk4")
    # Euler: x + dt F(x, u), angle wrapped; RK4: the true step env.step (wrapped)
    np.testing.assert_allclose(eu.step(X, U), env.wrap(X + env.dt * env.dynamics(X, U)), atol=1e-12)
    np.testing.assert_allclose(env.state_difference(rk.step(X, U), env.step(X, U)), 0.0, atol=1e-12)
    assert np.abs(eu.step(X, U) - rk.step(X, U)).max() > 1e-4
    # exact Jacobians agree with env.symbolic's
    for ms, meth in ((eu, "euler"), (rk, "rk4")):
        xn, Jx, Ju = ms.step_jac(X, U)
        ref = env.symbolic.step_with_jacobians(X, U, meth)
        np.testing.assert_allclose(xn, env.wrap(ref[0]), atol=1e-12)
        np.testing.assert_allclose(Jx, ref[1], atol=1e-12)
        np.testing.assert_allclose(Ju, ref[2], atol=1e-12)
    # the deriver's config picks the model; its objective uses that prediction
    V = QuadV(np.diag([5.0, 0.1]), [0.0, 0.0], wrap=[0])
    for meth, ms in (("euler", eu), ("rk4", rk)):
        d = qspd(env, V, model=meth, gamma=0.9)
        assert d.ms.method == meth
        xn = ms.step(X, U)
        np.testing.assert_allclose(d.objective(X, U)[0], env.reward(X, U, xn) + 0.9 * V.value(xn), rtol=1e-12)
    with pytest.raises(ConfigError, match=r"model = 'rk45' is invalid: must be one of 'euler', 'rk4'"):
        esrl.make("deriver", "qspd", model="rk45")


def test_abs_reward_kink_found_exactly():
    """Pendulum (2.7): rho has -|u|; the maximiser is often exactly u = 0 (a kink)."""
    env = esrl.make("env", "pendulum")
    V = QuadV(np.diag([5.0, 0.3]), [0.0, 0.0], wrap=[0])
    d = qspd(env, V, gamma=0.95)
    X = env.sample_initial_states(40, 5)
    U = d.act(X)
    grid = np.linspace(-2, 2, 4001)[:, None]
    at_kink = 0
    for k in range(len(X)):
        G = rhs_value(d.ms, V, 0.95, np.repeat(X[k:k + 1], len(grid), axis=0), grid)
        r = rhs_value(d.ms, V, 0.95, X[k:k + 1], U[k:k + 1])[0]
        assert r >= G.max() - 1e-9
        at_kink += U[k, 0] == 0.0
    assert at_kink > 0


def test_multicoil_and_warm_start():
    env = esrl.make("env", "magman", n_coils=5)
    V = QuadV(np.diag([1e3, 10.0]), env.goal)
    d = qspd(env, V, gamma=0.99)
    X = env.sample_initial_states(8, 0)
    d.reset(X)
    U = d.act(X)
    assert U.shape == (8, 5) and np.all(U >= 0) and np.all(U <= 0.6)
    R = rhs_value(d.ms, V, 0.99, X, U)
    C = d.coarse
    assert len(C) == 1 + 5 * 2  # the axes design: linear in m
    Gc = rhs_value(d.ms, V, 0.99, np.repeat(X, len(C), 0), np.tile(C, (8, 1))).reshape(8, len(C))
    assert np.all(R >= Gc.max(axis=1) - 1e-12)  # never worse than the best coarse start
    # an ascent from every start: the projected gradient vanishes at the result (first-order optimality)
    _, G = d.objective(X, U)
    span = env.action_high - env.action_low
    z = (U - env.action_low) / span
    pgrad = np.abs(z - np.clip(z + G * span, 0, 1))
    assert pgrad.max() < 1e-4 * np.abs(R).max()
    assert d.last_info["starts"] == 2
    U2 = d.act(env.step(X, U))  # the previous action is a start from now on
    assert d.last_info["starts"] == 2 and U2.shape == (8, 5)
    d.reset(X)
    assert d._prev is None


def test_coarse_designs():
    lo, hi = np.zeros(3), np.array([1.0, 2.0, 3.0])
    A = coarse_actions(lo, hi, 3, "axes")
    assert A.shape == (7, 3)
    np.testing.assert_allclose(A[0], [0.5, 1.0, 1.5])
    assert coarse_actions(lo, hi, 3, "full").shape == (27, 3)
    assert coarse_actions(lo, hi, 4, "axes").shape == (13, 3)
    env = esrl.make("env", "magman", n_coils=8)
    with pytest.raises(ConfigError, match="max_coarse"):
        esrl.make("deriver", "qspd", coarse_design="full", coarse_points=5, max_coarse=1000).check_env(env)
    with pytest.raises(ConfigError, match="coarse_design = 'x' is invalid"):
        esrl.make("deriver", "qspd", coarse_design="x")
    with pytest.raises(ConfigError, match="coarse_points = 0 is invalid"):
        esrl.make("deriver", "qspd", coarse_points=0)


def test_requires_grad():
    env = esrl.make("env", "pendulum")
    d = esrl.make("deriver", "qspd")
    assert d.requires == {"value", "grad"}
    with pytest.raises(ConfigError, match=r"deriver=qspd needs a V model with grad; ValueOnlyV offers only value"):
        d.bind(env, ValueOnlyV())


def test_env_without_symbolic_model_refused():
    class NoSym(Env):
        state_names = ("x",)
        action_names = ("u",)

    with pytest.raises(ConfigError, match="needs the env's symbolic model"):
        esrl.make("deriver", "qspd").check_env(NoSym.__new__(NoSym))


def test_maximize_box_rows_independent_and_bounded():
    """Separable concave quadratics with per-row optima inside and outside the box."""
    rng = np.random.default_rng(0)
    N, dim = 40, 3
    A = rng.uniform(0.5, 5.0, size=(N, dim))
    c = rng.uniform(-2.0, 2.0, size=(N, dim))

    def fg(U, rows):
        return -np.sum(A[rows] * (U - c[rows]) ** 2, axis=1), -2 * A[rows] * (U - c[rows])

    res = maximize_box(fg, np.zeros((N, dim)), -1.0, 1.0)
    np.testing.assert_allclose(res.u, np.clip(c, -1, 1), atol=1e-7)
    # Rosenbrock-like coupled rows (L-BFGS path: dense_max=0)
    def rosen(U, rows):
        x, y = U[:, 0], U[:, 1]
        f = -(100 * (y - x ** 2) ** 2 + (1 - x) ** 2)
        g = np.stack([400 * x * (y - x ** 2) + 2 * (1 - x), -200 * (y - x ** 2)], axis=1)
        return f, g

    for dense_max in (16, 0):
        res = maximize_box(rosen, np.tile([-1.2, 1.0], (3, 1)), [-2, -2], [2, 2], max_iter=200, dense_max=dense_max)
        np.testing.assert_allclose(res.u, 1.0, atol=1e-4)
        res = maximize_box(rosen, np.tile([-1.2, 1.0], (2, 1)), [-2, -2], [0.5, 2], max_iter=200,
                           dense_max=dense_max)
        np.testing.assert_allclose(res.u, [[0.5, 0.25]] * 2, atol=1e-4)


def test_affine_prediction_parts_match_the_euler_step():
    """Forward Euler of control-affine dynamics: x' = c + J u with dx'/du = J (exactly the step)."""
    for name, kw in (("pendulum", {}), ("magman", {"n_coils": 5}), ("drone", {})):
        env = esrl.make("env", name, **kw)
        ms = ModelStep(env, "euler")
        assert ms.affine and not ModelStep(env, "rk4").affine
        X = env.sample_initial_states(7, 3)
        U = np.random.default_rng(1).uniform(env.action_low, env.action_high, size=(7, env.n_actions))
        c, J = ms.affine_parts(X)
        xn, _, Ju = ms.step_jac(X, U)
        np.testing.assert_allclose(J, Ju, rtol=1e-12, atol=1e-15)
        np.testing.assert_allclose(env.wrap(c + np.einsum("bij,bj->bi", J, U)), xn, rtol=1e-12, atol=1e-12)
    with pytest.raises(ValueError, match="not affine"):
        ModelStep(esrl.make("env", "pendulum"), "rk4").affine_parts(X[:, :2])
    # a reward on the current state only (magman's (2.9)) vs one with an action term (pendulum's (2.7))
    assert ModelStep(esrl.make("env", "magman"), "euler").reward_state_only
    assert not ModelStep(esrl.make("env", "pendulum"), "euler").reward_state_only


@pytest.mark.parametrize("name,kw,method", [("magman", {"n_coils": 5}, "euler"), ("magman", {"n_coils": 3}, "rk4"),
                                            ("pendulum", {}, "euler")])
def test_decision_objective_equals_rhs(name, kw, method):
    from esrl.derivers.qspd import DecisionObjective

    env = esrl.make("env", name, **kw)
    V = QuadV(np.diag(np.linspace(1.0, 2.0, env.n_states)), env.goal,
              wrap=list(np.flatnonzero(env.wrap_mask)) or None)
    ms = ModelStep(env, method)
    X = env.sample_initial_states(6, 2)
    obj = DecisionObjective(ms, V, 0.97, X)
    assert obj.affine == (method == "euler")
    C = coarse_actions(env.action_low, env.action_high, 3)
    want = rhs_value(ms, V, 0.97, np.repeat(X, len(C), 0), np.tile(C, (6, 1))).reshape(6, len(C))
    np.testing.assert_allclose(obj.values(C), want, rtol=1e-12)
    k = np.array([0, 3, 3, 5, 1])
    U = np.random.default_rng(0).uniform(env.action_low, env.action_high, size=(5, env.n_actions))
    f, g = obj.fg(U, k)
    f0, g0 = rhs_value_and_grad(ms, V, 0.97, X[k], U)
    np.testing.assert_allclose(f, f0, rtol=1e-12)
    np.testing.assert_allclose(g, g0, rtol=1e-10, atol=1e-12 * np.abs(g0).max())


def test_vertex_trials_find_bang_bang_maxima_in_one_iteration():
    """Nearly linear objectives (a ridge of magman's kind: f = phi(a.u)): the maximum is the
    vertex the gradient points to; the side trial finds it in the second call, the plain method
    approaches it one bound at a time."""
    rng = np.random.default_rng(4)
    N, d = 30, 5
    a = rng.normal(size=(N, d)) * np.logspace(0, -3, d)  # far coils matter little

    def fg(U, rows):
        s = np.einsum("ij,ij->i", a[rows], U)
        return s - 0.01 * s ** 2, (1.0 - 0.02 * s)[:, None] * a[rows]

    U0 = np.full((N, d), 0.3)
    plain = maximize_box(fg, U0, 0.0, 0.6, max_iter=40, ftol=1e-9, xtol=1e-7, gtol=1e-8)
    side = maximize_box(fg, U0, 0.0, 0.6, max_iter=40, ftol=1e-9, xtol=1e-7, gtol=1e-8, vertex=True)
    vert = np.where(a > 0, 0.6, 0.0)
    np.testing.assert_array_equal(side.u, vert)
    assert side.n_calls == 2 < plain.n_calls
    assert np.all(side.f >= plain.f - 1e-9 * np.abs(plain.f).max())
    # an interior maximum: the vertex loses once, the row then converges as the plain method does
    c = rng.uniform(0.1, 0.5, size=(N, d))
    q = lambda U, rows: (-np.sum((U - c[rows]) ** 2, axis=1), -2 * (U - c[rows]))
    r1 = maximize_box(q, U0, 0.0, 0.6, vertex=True, segment=True)
    np.testing.assert_allclose(r1.u, c, atol=1e-7)


def test_flat_stop_ends_line_searches_in_rounding_noise():
    """An objective evaluated with rounding noise of 1e-9 (relative) near its maximum: the plain
    method backtracks in the noise until it stalls; with predicted_stop the rows stop at once,
    within ftol of the same maximum."""
    rng = np.random.default_rng(5)
    N, d = 40, 4
    c = rng.uniform(-0.5, 0.5, size=(N, d))
    w = rng.uniform(0.5, 2.0, size=(N, d))

    def fg(U, rows):
        f = 10.0 - np.sum(w[rows] * (U - c[rows]) ** 2, axis=1)
        f = f + 1e-8 * rng.uniform(-1, 1, size=f.shape)  # the noise of a V summing large terms
        return f, -2 * w[rows] * (U - c[rows])

    kw = dict(max_iter=40, ftol=1e-9, xtol=1e-12, gtol=1e-14)
    plain = maximize_box(fg, np.zeros((N, d)), -1.0, 1.0, **kw)
    flat = maximize_box(fg, np.zeros((N, d)), -1.0, 1.0, predicted_stop=True, **kw)
    assert flat.n_calls < plain.n_calls
    true = lambda U: 10.0 - np.sum(w * (U - c) ** 2, axis=1)
    assert np.all(true(flat.u) >= true(plain.u) - 1e-8 * 10)
    np.testing.assert_allclose(flat.u, c, atol=1e-4)


def test_side_trials_keep_the_decisions_of_the_plain_method():
    """QSPD on magman with 5 coils: the side trials and flat stops change the number of calls,
    not the attained R^s (within the optimiser's tolerance)."""
    env = esrl.make("env", "magman", n_coils=5)
    V = QuadV(np.diag([1e3, 10.0]), env.goal)
    X = env.sample_initial_states(40, 0)
    fast = qspd(env, V, gamma=0.99)
    plain = qspd(env, V, gamma=0.99, vertex_trials=False, segment_trials=False, predicted_stop=False)
    Uf, Up = fast.act(X), plain.act(X)
    Rf, Rp = rhs_value(fast.ms, V, 0.99, X, Uf), rhs_value(plain.ms, V, 0.99, X, Up)
    assert np.all(Rf >= Rp - 1e-8 * np.abs(Rp).max())
    assert fast.last_info["n_calls"] <= plain.last_info["n_calls"]


def test_maximize_box_given_first_evaluation():
    """fg0 (fg's values at U0) replaces the first call: same result, one call less."""
    rng = np.random.default_rng(2)
    N, d = 20, 3
    c = rng.uniform(-1.5, 1.5, size=(N, d))

    def fg(U, rows):
        return -np.sum((U - c[rows]) ** 2, axis=1) + np.sin(U).sum(1), -2 * (U - c[rows]) + np.cos(U)

    U0 = rng.uniform(-1, 1, size=(N, d))
    plain = maximize_box(fg, U0, -1.0, 1.0)
    given = maximize_box(fg, U0, -1.0, 1.0, fg0=fg(U0, np.arange(N)))
    np.testing.assert_allclose(given.u, plain.u, atol=1e-12)
    assert given.n_calls == plain.n_calls - 1


def test_qspd_merged_first_evaluation_same_decisions():
    """The coarse evaluation with gradients (affine prediction) gives the decisions of the
    separate coarse and first-call evaluations (rk4: no merge) of the same objective."""
    import esrl.derivers.qspd as Q

    env = esrl.make("env", "magman", n_coils=3)
    V = QuadV(np.diag([1e3, 10.0]), env.goal)
    X = env.sample_initial_states(12, 4)
    d = qspd(env, V, gamma=0.99)
    U1 = d.act(X)
    calls = d.last_info["n_calls"]
    old = Q.MERGE_MAX_COARSE
    try:
        Q.MERGE_MAX_COARSE = 0
        d2 = qspd(env, V, gamma=0.99)
        U2 = d2.act(X)
    finally:
        Q.MERGE_MAX_COARSE = old
    R1, R2 = rhs_value(d.ms, V, 0.99, X, U1), rhs_value(d.ms, V, 0.99, X, U2)
    np.testing.assert_allclose(R1, R2, rtol=1e-9)
    assert calls == d2.last_info["n_calls"]
