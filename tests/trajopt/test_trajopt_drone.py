"""esrl.trajopt on the 12-D drone (Table 5.6 settings): the fast paths against their references,
the guide controller, constraint options, ending at a frozen goal, one small end-to-end solve."""
from types import SimpleNamespace

import numpy as np
import pytest

import esrl
from esrl.trajopt import Problem, SolverConfig, TrajOptConfig, optimize
from esrl.trajopt.horizon import end_at_goal_freeze, make_problem
from esrl.trajopt.ilqr import _AL, _backward, _backward_mm
from esrl.trajopt.starts import initial_guesses


def drone():
    return esrl.make("env", "drone")


def _psd(rng, *shape):
    A = rng.normal(size=shape + (shape[-1],))
    return A @ np.swapaxes(A, -1, -2) + 0.1 * np.eye(shape[-1])


@pytest.mark.parametrize("n,m", [(12, 4), (7, 3), (8, 1)])
def test_backward_matmul_layout_matches_broadcast_layout(n, m):
    rng = np.random.default_rng(n + m)
    B, N = 5, 7
    H = _psd(rng, B, N, n + m)
    D = SimpleNamespace(A=np.eye(n) + 0.1 * rng.normal(size=(B, N, n, n)), Bu=rng.normal(size=(B, N, n, m)),
                        cx=rng.normal(size=(B, N, n)), cu=rng.normal(size=(B, N, m)),
                        cxx=H[:, :, :n, :n], cuu=H[:, :, n:, n:], cux=H[:, :, n:, :n])
    p = SimpleNamespace(n=n, u_low=-np.ones(m), u_high=np.ones(m))
    U = rng.uniform(-0.5, 0.5, (B, N, m))
    phi_x, phi_xx = rng.normal(size=(B, n)), _psd(rng, B, n)
    for mu in (np.zeros(B), np.full(B, 0.3)):
        a = _backward(p, D, U, phi_x, phi_xx, mu, np.zeros((B, N, m)), SolverConfig())
        b = _backward_mm(p, D, U, phi_x, phi_xx, mu, np.zeros((B, N, m)), SolverConfig())
        assert np.abs(a[0]).max() > 1e-3  # a non-trivial feed-forward, some of it clamped
        for x, y in zip(a, b):
            np.testing.assert_allclose(y, x, rtol=1e-9, atol=1e-10 * (1 + np.abs(x).max()))


def test_drone_transposed_step_is_bit_identical():
    env = drone()
    rng = np.random.default_rng(0)
    X = rng.uniform(env.state_low, env.state_high, (37, 12))
    X[:5, 2] = -0.01  # crashed: frozen
    U = rng.uniform(env.action_low, env.action_high, (37, 4))
    np.testing.assert_array_equal(env.integrate_t(X.T, U.T), env.integrate(X, U).T)
    p = Problem(env, 3)
    np.testing.assert_array_equal(p.step_t(np.ascontiguousarray(X.T), np.ascontiguousarray(U.T)), env.step(X, U).T)
    assert np.array_equal(env.step(X, U)[:5], X[:5])
    smooth = Problem(env, 3, post_step=False)  # the model without the crash freeze
    np.testing.assert_array_equal(smooth.step(X, U), env.integrate(X, U))


def test_drone_guide_controller_keeps_it_flying_to_the_goal():
    env = drone()
    x = np.zeros((3, 12))
    x[:, :3] = [[0.0, 0.0, 1.0], [2.0, -1.0, 1.5], [-1.0, 2.0, 0.8]]
    x[:, 3:6] = [[0.3, -0.2, 0.1], [0.0, 0.4, -0.3], [-0.5, 0.0, 0.0]]
    x[:, 6:9] = [[0.5, 0.0, 0.0], [0.0, -1.0, 0.5], [0.0, 0.0, 0.0]]
    minz = np.inf
    for _ in range(300):
        u = env.guide_action(x)
        assert np.all(u >= env.action_low) and np.all(u <= env.action_high)
        x = env.step(x, u)
        minz = min(minz, x[:, 2].min())
    assert minz > 0  # never crashed
    assert np.abs(x[:, :2] - 1.0).max() < 0.1 and np.all(x[:, 2] < 0.1)  # above the goal point, low
    assert np.abs(x[:, 3:]).max() < 0.2  # level and nearly at rest


def test_drone_guide_gains_per_row_equal_one_call_per_row():
    env = drone()
    rng = np.random.default_rng(5)
    X = rng.uniform(env.state_low, env.state_high, (6, 12))
    X[:, 2] = rng.uniform(0.3, 2.0, 6)
    G = {k: v * rng.uniform(0.3, 4.0, 6) for k, v in env.GUIDE.items()}  # every gain differs per row
    U = env.guide_action(X, gains=G)
    for i in range(6):
        np.testing.assert_array_equal(U[i], env.guide_action(X[i:i + 1], gains={k: float(v[i]) for k, v in G.items()})[0])
    assert np.abs(U - env.guide_action(X)).max() > 1e-3  # the gains are used


def test_drone_guide_glide_and_full_thrust_by_hand():
    """glide raises the height target by glide x the horizontal distance to the goal; full_thrust
    blends the thrust from the projection a . up (the default) to the norm |a|. Level and at rest,
    so the velocities vanish and up = e_z: T = m a_z, or m |a| with full_thrust = 1."""
    env = drone()
    c, G = env.config, env.GUIDE
    x = np.zeros((1, 12))
    x[0, :3] = [0.0, -1.0, 0.5]  # the goal is [1, 1, 0]: e = (1, 2, -0.5)
    e_xy = np.array([1.0, 2.0])
    a_xy = G["kp_xy"] * e_xy * min(1.0, G["a_xy_max"] / (G["kp_xy"] * np.linalg.norm(e_xy)))
    for glide in (0.0, 0.4):
        a_z = G["kp_z"] * (-0.5 + glide * np.sqrt(5.0)) + c.g
        T = env.guide_action(x, gains={"glide": glide})[0, 0]
        np.testing.assert_allclose(T, c.m * a_z, rtol=1e-12)
        T_full = env.guide_action(x, gains={"glide": glide, "full_thrust": 1.0})[0, 0]
        np.testing.assert_allclose(T_full, c.m * np.sqrt(a_xy @ a_xy + a_z ** 2), rtol=1e-12)
        T_half = env.guide_action(x, gains={"glide": glide, "full_thrust": 0.5})[0, 0]
        np.testing.assert_allclose(T_half, (T + T_full) / 2, rtol=1e-12)
    # the defaults are 0: the guide of every earlier result (and of the trajectory optimiser's starts)
    assert G["glide"] == 0.0 and G["full_thrust"] == 0.0


def test_perturbed_guide_draws_one_factor_per_nonzero_gain():
    """The retries' perturbed guide scales the nonzero gains only: the zero ones (glide,
    full_thrust) stay off and draw nothing, so the random starts after it do not move."""
    from esrl.trajopt.starts import policy_rollout

    env = drone()
    p = Problem(env, 5)
    x0 = np.r_[0.0, 0.0, 1.0, np.zeros(9)]
    rng = np.random.default_rng(7)
    U = policy_rollout(env, p, x0, 5, rng)
    nonzero = [k for k, v in env.GUIDE.items() if v != 0]
    ref = np.random.default_rng(7)
    gains = {k: env.GUIDE[k] * float(np.exp(ref.uniform(-0.5, 0.5))) for k in nonzero}
    assert rng.uniform() == ref.uniform()  # the same number of draws
    x = x0[None].copy()
    for k in range(5):  # independently: the guide with those gains in closed loop
        u = np.clip(env.guide_action(x, gains=gains), p.u_low, p.u_high)
        np.testing.assert_array_equal(U[k], u[0])
        x = p.step(x, u)


def test_policy_start_first_for_guided_env_only():
    env = drone()
    p = Problem(env, 20)
    x0 = np.r_[0.0, 0.0, 1.0, np.zeros(9)]
    g = initial_guesses(env, 20, 2, ["zero", "lqr"], np.random.default_rng(0), problem=p, x0=x0)
    np.testing.assert_allclose(g[0, 0], env.guide_action(x0[None])[0])
    assert np.all(g[1] == 0)  # then the zero start
    r = initial_guesses(env, 20, 3, ["policy"], np.random.default_rng(1), problem=p, x0=x0, include_zero=False)
    assert r.shape == (3, 20, 4) and not np.allclose(r[0], r[1])  # perturbed guides for retries
    pend = esrl.make("env", "pendulum")
    a = initial_guesses(pend, 10, 3, ["zero", "bang", "smooth"], np.random.default_rng(5))
    b = initial_guesses(pend, 10, 3, ["zero", "bang", "smooth", "policy"], np.random.default_rng(5))
    np.testing.assert_array_equal(a, b)  # no guide: "policy" is ignored


def test_state_dims_and_box_margin():
    env = drone()
    p = Problem(env, 10, state_dims=[2, 3, 4, 5])
    assert p.box_dims.tolist() == [2, 3, 4, 5] and p.n_box == 8
    assert Problem(env, 10).n_box == 24
    al = _AL(p, 2, np.ones(2), margin=0.01, ramp=4, horizons=np.array([10, 6]))
    X = np.zeros((2, 11, 12))
    X[:, :, 2] = 1.0  # mid-height: every residual is (bound distance) / span
    g = al.box(X, np.arange(2))
    lo_z = g[:, :, 0]  # (0 - z) / 2 + margin_k
    np.testing.assert_allclose(lo_z[0], -0.5 + 0.01 * np.clip((10 - np.arange(1, 11)) / 4, 0, 1))
    np.testing.assert_allclose(lo_z[1, :6], -0.5 + 0.01 * np.clip((6 - np.arange(1, 7)) / 4, 0, 1))
    assert lo_z[0, -1] == -0.5  # x_N: the plain box


def test_end_at_goal_freeze():
    env = drone()
    cfg = TrajOptConfig()
    p = make_problem(env, 6, cfg)
    X = np.zeros((7, 12))
    X[:, :2] = 1.0
    X[:4, 2] = [0.3, 0.2, 0.1, 0.0]  # on the ground, at rest, at the goal at k = 3
    U = np.ones((6, 4))
    U2, X2 = end_at_goal_freeze(env, p, U, X, cfg)
    assert len(U2) == 3 and len(X2) == 4
    X[3, 0] = 1.5  # frozen away from the goal: left for verify to reject
    U3, X3 = end_at_goal_freeze(env, p, U, X, cfg)
    assert len(U3) == 6


def _preset_cfg(**kw):
    solver = SolverConfig(tol=1e-6, tol_early=1e-3, mu_small_step=0.1, box_margin=0.002, box_margin_ramp=10)
    base = dict(solver=solver, horizon_max=80, state_dims=[2, 3, 4, 5], model_post_step=False, n_starts=2,
                retries=1, retry_starts=["policy"], horizon_growth=2.0, horizon_search="truncate")
    base.update(kw)
    return TrajOptConfig(**base)


def test_drone_optimize_reaches_goal_verified_and_reproducible():
    env = drone()
    x0 = np.array([[1.3, 0.8, 0.4, 0.1, -0.1, 0.05, 0.2, -0.1, 0.0, 0.2, -0.2, 0.1]])
    cfg = _preset_cfg()
    t = optimize(env, x0, cfg, np.random.default_rng(0))[0]
    assert t.ok, t.status
    # the true env reproduces every transition and the last state is at the goal
    np.testing.assert_allclose(env.step(t.states[:-1], t.actions), t.next_states, atol=1e-12)
    assert np.abs(env.state_difference(t.next_states, t.states[1:])).max() < 1e-5
    assert np.abs((t.states[-1] - env.goal) / (env.state_high - env.state_low)).max() <= 1e-3
    assert np.all(t.states[:-1, 2] > 0)  # touches the ground only at the end
    again = optimize(env, x0, cfg, np.random.default_rng(0))[0]
    np.testing.assert_array_equal(again.actions, t.actions)


def test_diverging_start_is_reported_nonfinite_without_numpy_warnings():
    # a start whose rollout overflows ends with status "nonfinite" (and is retried by the
    # sampler); the overflow itself is expected and must not flood the log with RuntimeWarnings
    import warnings

    from esrl.trajopt.ilqr import solve

    env = drone()
    p = Problem(env, 20)
    x0 = np.array([[1.3, 0.8, 0.4, 0.1, -0.1, 0.05, 1e200, -0.1, 0.0, 0.2, -0.2, 0.1]])
    ok_x0 = np.array([[1.3, 0.8, 0.4, 0.1, -0.1, 0.05, 0.2, -0.1, 0.0, 0.2, -0.2, 0.1]])
    U0 = np.tile(env.goal_action, (2, 20, 1))
    with warnings.catch_warnings():
        warnings.simplefilter("error", RuntimeWarning)
        r = solve(p, np.vstack([x0, ok_x0]), U0, SolverConfig(max_iterations=5))
    assert r.status[0] == "nonfinite"
    assert r.status[1] != "nonfinite" and np.isfinite(r.cost[1])
