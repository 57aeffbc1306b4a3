"""Session 8 audit of the issue-4 derivers: cases the other deriver tests do not cover (several
action dimensions on non-symmetric boxes, non-square state boxes, configs the pipeline alters
after they were checked). Every expectation is hand-derived or an independent reference."""
import numpy as np
import pytest
from numpy.polynomial import chebyshev as C

import esrl
from esrl.derivers.bellman import action_product
from esrl.derivers.cheby import series_eval
from esrl.derivers.model_step import ModelStep
from esrl.derivers.qspd import DecisionObjective, coarse_actions, rhs_value
from esrl.envs.base import Env
from esrl.models.base import VModel
from esrl.pipeline import model_horizon
from quadratic_v import QuadV


class ShiftEnv(Env):
    """x' = x + u (n = m) in the given boxes, reward 0: G_x(u) = gamma V(x + u)."""

    def __init__(self, action_low, action_high, state_low=None, state_high=None):
        m = len(action_low)
        self.state_names = tuple(f"x{i}" for i in range(m))
        self.action_names = tuple(f"u{i}" for i in range(m))
        self.state_low = np.full(m, -10.0) if state_low is None else np.asarray(state_low, float)
        self.state_high = np.full(m, 10.0) if state_high is None else np.asarray(state_high, float)
        self.action_low, self.action_high = np.asarray(action_low, float), np.asarray(action_high, float)
        self.wrap_mask = np.zeros(m, bool)
        self.goal = np.zeros(m)
        self.dt = 1.0

    def step(self, x, u):
        return np.asarray(x, float) + np.asarray(u, float)

    def reward(self, x, u, x_next):
        return np.zeros(len(x))


class FnV(VModel):
    capabilities = frozenset({"value"})

    def __init__(self, fn, actions=None):
        self.fn, self.info = fn, {}
        self.actions = None if actions is None else np.asarray(actions, float)

    def value(self, x):
        return self.fn(np.atleast_2d(np.asarray(x, float)))


# ------------------------------------------------------------------------------------------- cheby
def test_cheby_3d_magman_box_against_brute_force_of_the_same_polynomial():
    """3 action dims on magman's non-symmetric box [0, 0.6]^3: the chosen action's polynomial value
    is at least the maximum of that polynomial on a dense 31^3 grid (an independent search), and
    the action is inside the box; the fit interpolates a cubic surface exactly (degree 3 of 7 points)."""
    lo, hi = [0.0] * 3, [0.6] * 3
    env = ShiftEnv(lo, hi)
    # G(u) = gamma V(x + u), cubic in u: a peak at the interior, a ridge to the box edge for others
    V = FnV(lambda y: -(y[:, 0] - 0.21) ** 2 - 2 * (y[:, 1] - 0.5) ** 2 + y[:, 2] ** 3 - 0.4 * y[:, 2]
            + 0.3 * y[:, 0] * y[:, 1])
    d = esrl.make("deriver", "cheby", gamma=1.0, grid_points=[7], degree=[3])
    d.check_env(env)
    d.bind(env, V)
    X = np.array([[0.0, 0.0, 0.0], [0.1, -0.3, 0.2], [-0.4, 0.2, -0.5], [0.3, 0.3, -0.1]])
    coef = d.polynomial(X)
    ub, pmax = d.maximize(coef)
    ax = np.linspace(-1, 1, 31)
    grid = action_product([ax] * 3)
    dense = series_eval(coef, np.broadcast_to(grid, (len(X),) + grid.shape).copy()).max(axis=1)
    assert np.all(pmax >= dense - 1e-12)
    u = d.act(X)
    assert np.all((u >= 0.0) & (u <= 0.6))
    # the polynomial is the surface itself (degree 3 fits a cubic exactly): compare with G directly
    for b in range(len(X)):
        G = V.value(X[b] + (0.3 + 0.3 * grid))
        assert V.value(X[b:b + 1] + u[b:b + 1])[0] >= G.max() - 1e-9


@pytest.mark.parametrize("m,points", [(2, [27]), (3, [7])])
def test_cheby_nd_never_below_its_search_grid_on_random_polynomials(m, points):
    """The documented guarantee of the several-dimension maximisation: P at the result is at least
    the maximum of P on the dense search grid (the polish never lowers P), and the result is in
    the box; checked on random tensor Chebyshev series (many competing local maxima)."""
    env = ShiftEnv([0.0] * m, [0.6] * m)
    d = esrl.make("deriver", "cheby", gamma=1.0, grid_points=points)
    d.check_env(env)
    d.bind(env, FnV(lambda y: -(y ** 2).sum(axis=1)))
    coef = np.random.default_rng(11).normal(size=(60,) + tuple(k + 1 for k in d.degrees))
    ub, pmax = d.maximize(coef)
    assert np.all(np.abs(ub) <= 1.0)
    np.testing.assert_allclose(series_eval(coef, ub[:, None, :])[:, 0], pmax, rtol=1e-12, atol=1e-12)
    grid = action_product(d.search_axes)
    on_grid = series_eval(coef, np.broadcast_to(grid, (len(coef),) + grid.shape).copy()).max(axis=1)
    assert np.all(pmax >= on_grid - 1e-12)


def test_cheby_fixed_action_dimension():
    """A dimension with action_low == action_high is held at its value; the other is maximised."""
    env = ShiftEnv([0.0, 0.25], [0.6, 0.25])
    d = esrl.make("deriver", "cheby", gamma=1.0, grid_points=[9])
    d.check_env(env)
    d.bind(env, FnV(lambda y: -(y[:, 0] - 0.37) ** 2 - y[:, 1] ** 2))
    u = d.act(np.array([[0.0, 0.0], [0.1, 3.0]]))
    np.testing.assert_allclose(u, [[0.37, 0.25], [0.27, 0.25]], atol=1e-9)


# -------------------------------------------------------------------------------------------- qspd
@pytest.mark.parametrize("name,kw,method", [("double_pendulum", {}, "euler"), ("double_pendulum", {}, "rk4"),
                                            ("magman", {"n_coils": 3}, "rk4")])
def test_qspd_decision_gradient_vs_central_differences(name, kw, method):
    """dR/du of the objective QSPD optimises (DecisionObjective.fg: the affine fast path for Euler
    on the control-affine double pendulum, the general path for RK4) against central differences
    of R itself; per-dimension action bounds differ (double pendulum [-3, 3] x [-1, 1])."""
    env = esrl.make("env", name, **kw)
    n, m = env.n_states, env.n_actions
    rng = np.random.default_rng(5)
    A = rng.normal(size=(n, n))
    V = QuadV(A @ A.T / n + 0.1 * np.eye(n), env.goal, wrap=list(np.flatnonzero(env.wrap_mask)) or None)
    ms = ModelStep(env, method)
    X = env.sample_initial_states(5, 3)
    lo, hi = env.action_low, env.action_high
    U = rng.uniform(lo + 0.1 * (hi - lo), hi - 0.1 * (hi - lo), size=(5, m))
    obj = DecisionObjective(ms, V, 0.97, X)
    assert obj.affine == (method == "euler")
    f, g = obj.fg(U, np.arange(5))
    np.testing.assert_allclose(f, rhs_value(ms, V, 0.97, X, U), rtol=1e-12)
    gfd = np.zeros_like(g)
    for j in range(m):
        e = 1e-6 * (hi[j] - lo[j])
        Up, Um = U.copy(), U.copy()
        Up[:, j] += e
        Um[:, j] -= e
        gfd[:, j] = (rhs_value(ms, V, 0.97, X, Up) - rhs_value(ms, V, 0.97, X, Um)) / (2 * e)
    np.testing.assert_allclose(g, gfd, rtol=1e-5, atol=1e-6 * np.abs(gfd).max())


def test_qspd_never_worse_than_its_starts_on_the_double_pendulum():
    """The applied action's R is >= R at the coarse best action (first step) and >= R at the
    previous action (second step, same states), and no dense-grid action is better by more than
    the grid can resolve."""
    env = esrl.make("env", "double_pendulum")
    V = QuadV(np.diag([2.0, 0.2, 1.0, 0.1]) + 0.05, env.goal, wrap=[0, 2])
    d = esrl.make("deriver", "qspd", gamma=0.97)
    d.bind(env, V)
    X = env.sample_initial_states(8, 2)
    d.reset(X)
    u1 = d.act(X)
    R = lambda U: rhs_value(d.ms, V, 0.97, X, U)  # noqa: E731
    Cs = d.coarse
    Rc = rhs_value(d.ms, V, 0.97, np.repeat(X, len(Cs), 0), np.tile(Cs, (len(X), 1))).reshape(len(X), -1)
    assert np.all(R(u1) >= Rc.max(axis=1) - 1e-12)
    u2 = d.act(X)
    assert np.all(R(u2) >= R(u1) - 1e-12)
    lo, hi = env.action_low, env.action_high
    g = action_product([np.linspace(lo[j], hi[j], 61) for j in range(2)])
    Rg = rhs_value(d.ms, V, 0.97, np.repeat(X, len(g), 0), np.tile(g, (len(X), 1))).reshape(len(X), -1)
    assert np.all(R(u2) >= Rg.max(axis=1) - 1e-9)


def test_coarse_single_level_is_the_centre():
    """coarse_points = 1: the one coarse action is the box centre (np.linspace(lo, hi, 1) is lo)."""
    lo, hi = np.array([0.0, -3.0]), np.array([0.6, 1.0])
    np.testing.assert_allclose(coarse_actions(lo, hi, 1, "full"), [[0.3, -1.0]])
    np.testing.assert_allclose(coarse_actions(lo, hi, 1, "axes"), [[0.3, -1.0]])
    # 3 levels, "axes": the centre, then per dimension its two bounds with the other at the centre
    np.testing.assert_allclose(coarse_actions(lo, hi, 3, "axes"),
                               [[0.3, -1.0], [0.0, -1.0], [0.6, -1.0], [0.3, -3.0], [0.3, 1.0]])


# -------------------------------------------------------------------------------------------- rspd
def test_rspd_adaptive_min_horizon_above_the_model_horizon():
    """The pipeline lowers H to the fitted model's horizon after the config (min_horizon <= horizon)
    was checked; min_horizon above that H is capped at H (it indexed past the plan before)."""
    env = esrl.make("env", "pendulum")
    V = QuadV(np.diag([5.0, 0.1]), env.goal, wrap=[0])
    d = esrl.make("deriver", "rspd", horizon=20, min_horizon=12, adaptive_horizon=True, iterations=3)
    d.config.horizon = model_horizon(d.config, 4)  # as pipeline.run: max(4, min_model_horizon = 10)
    assert d.config.horizon == 10
    d.bind(env, V)
    X = np.array([[2.0, 0.0], [1.0, 0.0], [0.2, 0.0]])  # V rises along the sequence below
    d.reset(X[:1])
    for x in X:
        u = d.act(x[None, :])
        assert d.last_info["horizons"].tolist() == [10]  # min(12, H) = H: never shorter, never longer
        assert env.action_low[0] <= u[0, 0] <= env.action_high[0]


# ------------------------------------------------------------------------------------------- proxy
def covered(P, V, states, flags, actions):
    m = FnV(P, actions)
    m.coverage = np.asarray(flags, bool)
    m.coverage_states = np.asarray(states, float)
    m.capabilities = frozenset({"value", "coverage"})
    m.fallback_model = V
    return m


def test_hybrid_nearest_sample_on_a_non_square_state_box():
    """State box [0, 1] x [0, 100]: scaled to [0, 1]^2 the sample (0, 50) is nearest to x = (0.2, 54)
    (distances 0.204 vs 0.800); unscaled it is (1, 55) (4.005 vs 1.281). The flag of that sample
    decides P (covered) or the numeric RHS."""
    env = ShiftEnv([-1.0, -1.0], [1.0, 1.0], state_low=[0.0, 0.0], state_high=[1.0, 100.0])
    U = [[-1.0, 0.0], [1.0, 0.0]]
    P = lambda y: -y[:, 0]          # noqa: E731  P prefers u_0 = -1
    V = FnV(lambda y: y[:, 0])      # the numeric V prefers u_0 = +1 (reward 0)
    m = covered(P, V, [[0.0, 50.0], [1.0, 55.0]], [True, False], U)
    x = np.array([[0.2, 54.0]])
    d = esrl.make("deriver", "hybrid", gamma=0.9)
    d.bind(env, m)
    np.testing.assert_allclose(d.act(x), [[-1.0, 0.0]])
    assert d.last_covered.tolist() == [True]
    d = esrl.make("deriver", "hybrid", gamma=0.9, nn_scaled=False)
    d.bind(env, m)
    np.testing.assert_allclose(d.act(x), [[1.0, 0.0]])
    assert d.last_covered.tolist() == [False]


def test_hybridgrid_default_grid_in_two_action_dims():
    """HybridGrid's default A: 11 points per dimension, both bounds included, on a non-symmetric
    box; covered states take argmax_A P, the others argmax_A of the numeric RHS."""
    env = ShiftEnv([0.0, -3.0], [0.6, 1.0])
    P = lambda y: -(y[:, 0] - 0.02) ** 2 - (y[:, 1] + 2.2) ** 2   # noqa: E731  peak at x' = (0.02, -2.2)
    V = FnV(lambda y: -(y[:, 0] - 0.64) ** 2 - (y[:, 1] - 0.6) ** 2)
    m = covered(P, V, [[-5.0, 0.0], [5.0, 0.0]], [True, False], None)
    d = esrl.make("deriver", "hybridgrid", gamma=1.0)
    d.check_env(env)
    d.bind(env, m)
    assert d.actions.shape == (121, 2)
    for j, (a, b) in enumerate([(0.0, 0.6), (-3.0, 1.0)]):
        np.testing.assert_allclose(np.unique(d.actions[:, j]), np.linspace(a, b, 11), atol=1e-15)
    u = d.act(np.array([[-0.1, 0.0], [0.1, 0.0]]))  # x' = x + u: u = peak - x
    # grid steps 0.06 and 0.4: the actions (0.12, -2.2) and (0.54, 0.6) to the peaks are grid points
    np.testing.assert_allclose(u, [[0.12, -2.2], [0.54, 0.6]], atol=1e-12)
    assert d.last_covered.tolist() == [True, False]


# --------------------------------------------------------------------------------------- model step
def test_fused_selection_with_substeps_is_fast_and_exact():
    """The fused-path choice for env.substeps > 1 no longer runs the cse of the composed RK4
    expression when substeps x the operations of one substep exceed the limit (the double
    pendulum with 2 substeps took minutes in ModelStep(...) before); the prediction stays the
    stage-wise RK4 step with exact Jacobians."""
    import time

    import sympy

    from esrl.derivers.model_step import FUSED_MAX_OPS, _Fused

    env1 = esrl.make("env", "pendulum")
    for method in ("euler", "rk4"):  # one substep: the same expressions as env.symbolic builds
        one = _Fused.one_substep(env1.symbolic, method)
        assert all(sympy.simplify(a - b) == 0 for a, b in zip(one, env1.symbolic.step_expr(method)))
    env2 = esrl.make("env", "pendulum", substeps=2)  # the bound is below the composed count
    assert 2 * _Fused._cse_ops(_Fused.one_substep(env2.symbolic, "rk4")) <= _Fused.ops(env2.symbolic, "rk4")
    env = esrl.make("env", "double_pendulum", substeps=2)
    t = time.perf_counter()
    ms = ModelStep(env, "rk4")
    assert time.perf_counter() - t < 20.0 and ms._fused is None
    assert not _Fused.ops_within(env.symbolic, "rk4", FUSED_MAX_OPS)
    X = env.sample_initial_states(3, 0)
    U = np.random.default_rng(0).uniform(env.action_low, env.action_high, (3, 2))
    np.testing.assert_allclose(ms.step(X, U), env.step(X, U), rtol=0, atol=1e-12)
    _, _, Ju = ms.step_jac(X, U)
    e = 1e-6
    Jfd = np.stack([(ms.step(X, U + e * np.eye(2)[j]) - ms.step(X, U - e * np.eye(2)[j])) / (2 * e) for j in range(2)], -1)
    np.testing.assert_allclose(Ju, Jfd, rtol=1e-6, atol=1e-8 * np.abs(Jfd).max())
