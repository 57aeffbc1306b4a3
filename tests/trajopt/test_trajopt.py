"""esrl.trajopt: box-iLQR against closed forms, gradients, swing-up multi-start, failures, learner."""
from dataclasses import dataclass
from typing import Any

import numpy as np
import pytest

import esrl
from esrl.envs.base import Env, EnvConfig
from esrl.envs.rewards import RewardConfig
from esrl.trajopt import Problem, SolverConfig, TrajOptConfig, TrajectoryDataset, box_qp, optimize, solve
from esrl.trajopt.ilqr import cost_gradient
from esrl.trajopt.starts import initial_guesses, zero_guess

CH5 = dict(name="pseudo_huber", on="state", q=[100.0, 1.0], r=[0.1], scale=1.0, cos_dims=[0])


@dataclass
class LinConfig(EnvConfig):
    name: str = "lin_test"
    reward: Any = None


class DoubleIntegrator(Env):
    """p'' = u: RK4 of a linear system is exact and linear, x+ = Ad x + Bd u."""

    Config = LinConfig
    state_names = ("p", "v")
    action_names = ("a",)
    default_state_low = (-50.0, -50.0)
    default_state_high = (50.0, 50.0)
    default_action_low = (-100.0,)
    default_action_high = (100.0,)
    default_goal = (0.0, 0.0)

    def dynamics_t(self, xt, ut):
        return np.stack([xt[1], ut[0]])

    def symbolic_dynamics(self, x, u):
        import sympy

        return sympy.Matrix([x[1], u[0]])


class Integrator(Env):
    """x' = u (1-D): with dt = 1, x+ = x + u exactly."""

    Config = LinConfig
    state_names = ("x",)
    action_names = ("u",)
    default_state_low = (-100.0,)
    default_state_high = (100.0,)
    default_action_low = (-2.0,)
    default_action_high = (2.0,)
    default_goal = (0.0,)

    def dynamics_t(self, xt, ut):
        return np.array(ut[:1], dtype=np.float64, copy=True)

    def symbolic_dynamics(self, x, u):
        import sympy

        return sympy.Matrix([u[0]])


def pendulum():
    return esrl.make("env", "pendulum", dt=0.02, reward=CH5)


def test_lq_matches_riccati():
    q, r, dt, N = np.array([1.0, 0.5]), 0.1, 0.1, 30
    env = DoubleIntegrator(LinConfig(dt=dt, reward=RewardConfig(name="quadratic", on="state", q=list(q), r=[r])))
    A = np.array([[1.0, dt], [0.0, 1.0]])  # RK4 of the double integrator is exact
    B = np.array([[dt * dt / 2], [dt]])
    Q, R = np.diag(q), np.array([[r]])
    P = np.zeros((2, 2))
    Ks = []
    for _ in range(N):
        K = np.linalg.solve(R + B.T @ P @ B, B.T @ P @ A)
        P = Q + A.T @ P @ (A - B @ K)
        Ks.append(K)
    Ks = Ks[::-1]
    x0 = np.array([3.0, -1.0])
    x, U_ref = x0.copy(), []
    for K in Ks:
        u = -K @ x
        U_ref.append(u)
        x = A @ x + B @ u
    p = Problem(env, N, terminal="free")
    res = solve(p, x0[None], np.zeros((1, N, 1)), SolverConfig(tol=1e-12, tol_grad=1e-12))
    assert res.status[0] == "ok"
    np.testing.assert_allclose(res.U[0], np.array(U_ref), atol=1e-7)
    np.testing.assert_allclose(res.cost[0], x0 @ P @ x0, rtol=1e-9)
    assert res.iterations[0] <= 3  # Newton on a quadratic: one step, one to confirm


def test_box_qp_clips_hand_checkable():
    # 0.5 * 2 x^2 - 10 x: unconstrained optimum 5, box [-1, 1] -> 1, clamped
    x, free, _ = box_qp(np.array([[[2.0]]]), np.array([[-10.0]]), np.array([[-1.0]]), np.array([[1.0]]))
    assert x[0, 0] == 1.0 and not free[0, 0]
    # 2-D against brute force on a fine grid
    rng = np.random.default_rng(0)
    M = rng.normal(size=(5, 2, 2))
    H = M @ np.swapaxes(M, 1, 2) + 0.5 * np.eye(2)
    g = rng.normal(size=(5, 2)) * 3
    lo, hi = -np.ones((5, 2)) * 0.5, np.ones((5, 2)) * 0.7
    x, free, _ = box_qp(H, g, lo, hi)
    grid = np.stack(np.meshgrid(np.linspace(-0.5, 0.7, 601), np.linspace(-0.5, 0.7, 601)), -1).reshape(-1, 2)
    for b in range(5):
        f = 0.5 * np.einsum("ki,ij,kj->k", grid, H[b], grid) + grid @ g[b]
        fx = 0.5 * x[b] @ H[b] @ x[b] + g[b] @ x[b]
        assert fx <= f.min() + 1e-9
        assert np.all(x[b] >= lo[b] - 1e-12) and np.all(x[b] <= hi[b] + 1e-12)


def test_ilqr_clips_unconstrained_optimum_1d():
    # J = q x0^2 + r u0^2 + q (x0 + u0)^2 + r u1^2: u0* = -q x0 / (q + r) = -5 outside |u| <= 2 -> -2
    env = Integrator(LinConfig(dt=1.0, reward=RewardConfig(name="quadratic", on="state", q=[1.0], r=[1.0])))
    p = Problem(env, 2, terminal="free")
    res = solve(p, np.array([[10.0]]), np.zeros((1, 2, 1)))
    assert res.status[0] == "ok"
    np.testing.assert_allclose(res.U[0, :, 0], [-2.0, 0.0], atol=1e-9)
    np.testing.assert_allclose(res.cost[0], 100 + 4 + 64, rtol=1e-12)
    assert np.all(np.abs(res.U) <= 2.0)


def test_cost_gradient_matches_finite_differences():
    env = pendulum()
    N = 15
    p = Problem(env, N, terminal="free")
    rng = np.random.default_rng(1)
    U = rng.uniform(-1.5, 1.5, size=(1, N, 1))
    x0 = np.array([[2.0, -3.0]])
    J, g = cost_gradient(p, x0, U)
    eps = 1e-6
    fd = np.empty(N)
    for k in range(N):
        Up, Um = U.copy(), U.copy()
        Up[0, k, 0] += eps
        Um[0, k, 0] -= eps
        cp = p.stage_costs(p.rollout(x0, Up), Up).sum()
        cm = p.stage_costs(p.rollout(x0, Um), Um).sum()
        fd[k] = (cp - cm) / (2 * eps)
    np.testing.assert_allclose(g[0, :, 0], fd, rtol=1e-5, atol=1e-6 * np.abs(fd).max())


def test_swing_up_needs_multi_start():
    env = pendulum()
    N = 150  # the evaluation horizon T_sim / dt = 3 / 0.02
    x0 = np.array([np.pi, 0.0])
    # naive: one zero-control start directly at N
    p = Problem(env, N)
    naive = solve(p, x0[None], zero_guess(env, N)[None], SolverConfig())
    # multi-start with continuation in N
    cfg = TrajOptConfig(horizon_max=N, n_starts=6, horizon_search="none")
    t = optimize(env, x0[None], cfg, np.random.default_rng(0), search=False)[0]
    assert t.ok and t.horizon == N
    assert abs(t.states[-1, 0]) < 0.05 and abs(t.states[-1, 1]) < 0.2
    naive_cost = naive.cost[0] if naive.status[0] == "ok" else np.inf
    assert t.cost < 0.8 * naive_cost  # the naive start ends in a worse local minimum (or fails)
    assert t.cost < 3800  # the swing-up optimum is about 3753


def test_impossible_horizon_is_reported_failed():
    env = pendulum()
    cfg = TrajOptConfig(horizon_max=10, horizon_min=10, n_starts=3, retries=1,
                        solver=SolverConfig(max_iterations=80, max_outer=6))
    t = optimize(env, np.array([[np.pi, 0.0]]), cfg, np.random.default_rng(0))[0]
    assert not t.ok and t.status in ("goal_not_reached", "not_converged", "state_violation")
    assert t.actions.shape[0] == 0 and np.isnan(t.cost)


def learner_overrides():
    return dict(n_train_samples=30, n_train_trajectories=2, n_test_samples=10, n_test_trajectories=1,
                horizon_max=40, seed=3,
                trajopt=dict(n_starts=3, horizon_search="truncate", retries=0, batch_states=3, horizon_start=1.0,
                             solver=dict(max_iterations=150)))


def small_pendulum():
    # a smaller state box: every Sobol state is solvable within the short test horizon
    return esrl.make("env", "pendulum", dt=0.02, reward=CH5, state_low=[-1.0, -5.0], state_high=[1.0, 5.0])


def test_learner_counts_dataset_and_determinism(tmp_path):
    env = small_pendulum()
    learner = esrl.make("learner", "trajopt", **learner_overrides())
    res = learner.learn(env, seed=0)
    assert res.model is None
    ds = res.info["dataset"]
    assert isinstance(ds, TrajectoryDataset)
    assert ds.n_trajectories("train") >= 2 and ds.n_samples("train") >= 30
    assert ds.n_trajectories("test") >= 1 and ds.n_samples("test") >= 10
    # samples are true transitions of the env
    np.testing.assert_allclose(env.step(ds.states, ds.actions), ds.next_states, atol=1e-12)
    np.testing.assert_allclose(env.reward(ds.states, ds.actions, ds.next_states), ds.rewards, atol=1e-9)
    assert np.all(ds.actions >= env.action_low) and np.all(ds.actions <= env.action_high)
    # every trajectory ends at the goal
    assert np.all(np.abs(env.state_difference(ds.traj_final, env.goal)) / (env.state_high - env.state_low) <= 1e-3)
    fd = learner.fit_data(env, "sobol", 16, seed=0)
    for name in ("current", "next", "goal", "support", "test"):
        assert name in fd.point_sets
    for name in ("reward", "target", "test_lengths", "state_low", "state_high", "wrap_mask"):
        assert name in fd.arrays
    assert fd.point_sets["support"].shape == (16, 2) and fd.gamma == 0.95
    assert fd.arrays["test_lengths"].sum() == len(fd.point_sets["test"])
    # target = r_k + gamma * target_{k+1} along every trajectory, last = last reward
    tr = ds.trajectory[ds.traj_split[ds.trajectory] == 0]
    t = fd.arrays["target"]
    r = fd.arrays["reward"]
    same = tr[:-1] == tr[1:]
    np.testing.assert_allclose(t[:-1][same], r[:-1][same] + 0.95 * t[1:][same], rtol=1e-12)
    last = np.r_[~same, True]
    np.testing.assert_allclose(t[last], r[last], rtol=1e-12)
    # save / load round trip
    ds.save(tmp_path / "data.npz")
    back = TrajectoryDataset.load(tmp_path / "data.npz")
    for k in TrajectoryDataset._ARRAYS:
        np.testing.assert_array_equal(getattr(back, k), getattr(ds, k))
    assert back.gamma == ds.gamma and back.meta["sampler"] == "sobol"
    # determinism from the seed
    again = esrl.make("learner", "trajopt", **learner_overrides()).learn(env, seed=0).info["dataset"]
    np.testing.assert_array_equal(again.states, ds.states)
    np.testing.assert_array_equal(again.actions, ds.actions)


def test_config_errors_name_the_value():
    with pytest.raises(esrl.ConfigError, match="n_starts"):
        esrl.make("learner", "trajopt", trajopt=dict(n_starts=0))
    with pytest.raises(esrl.ConfigError, match="horizon_search"):
        esrl.make("learner", "trajopt", trajopt=dict(horizon_search="golden"))
    with pytest.raises(esrl.ConfigError, match="sampler"):
        esrl.make("learner", "trajopt", sampler="grid")
    with pytest.raises(esrl.ConfigError, match="starts"):
        TrajOptConfig(starts=["lucky"])


def test_initial_guesses_deterministic_and_in_box():
    env = pendulum()
    a = initial_guesses(env, 50, 6, ["zero", "bang", "smooth"], np.random.default_rng(5))
    b = initial_guesses(env, 50, 6, ["zero", "bang", "smooth"], np.random.default_rng(5))
    np.testing.assert_array_equal(a, b)
    assert a.shape == (6, 50, 1) and np.all(a[0] == 0)
    assert np.all(a >= -2) and np.all(a <= 2)


def test_reference_returns_and_failures():
    from esrl.trajopt import reference_returns

    env = small_pendulum()
    cfg = TrajOptConfig(horizon_max=30, n_starts=2, retries=0, horizon_start=1.0,
                        solver=SolverConfig(max_iterations=100, max_outer=6))
    x0s = np.array([[0.5, 0.0], [np.pi, 0.0]])  # the second cannot swing up in 0.06 s
    rets, statuses = reference_returns(env, x0s, 3, cfg)
    assert statuses[0] != "ok" or rets[0] <= 0
    assert statuses[1] != "ok" and np.isnan(rets[1])
    rets, statuses = reference_returns(env, x0s[:1], 30, cfg)
    assert statuses == ["ok"] and np.isfinite(rets[0]) and rets[0] < 0


def test_per_trajectory_horizons_match_separate_solves():
    # two horizons in one batch (frozen tails) = the two problems solved separately
    from esrl.trajopt.ilqr import solve as solve_
    env = pendulum()
    x0 = np.array([[np.pi, 0.0], [1.0, 2.0]])
    Ns = (60, 100)
    sep = [solve_(Problem(env, N), x[None], zero_guess(env, N)[None] + 0.1) for N, x in zip(Ns, x0)]
    U0 = np.stack([np.r_[zero_guess(env, N) + 0.1, np.zeros((100 - N, 1))] for N in Ns])
    both = solve_(Problem(env, 100), x0, U0, horizons=np.array(Ns))
    for j, r in enumerate(sep):
        assert both.status[j] == r.status[0] == "ok"
        np.testing.assert_allclose(both.cost[j], r.cost[0], rtol=1e-9)
        np.testing.assert_allclose(both.U[j, :Ns[j]], r.U[0], atol=1e-8)
    assert np.all(both.X[0, 60:] == both.X[0, 60])  # frozen after its own horizon


def test_box_qp_active_set_and_enumeration_hand_checkable():
    from esrl.trajopt.ilqr import box_qp_active_set, box_qp_enum
    H = np.array([[[2.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 4.0]]])
    g = np.array([[-4.0, 0.5, 1.0]])  # unconstrained optimum (2, -0.5, -0.25)
    lo, hi = np.array([[-1.0, -1.0, 0.0]]), np.array([[1.0, 1.0, 1.0]])
    for x, free, _ in (box_qp_enum(H, g, lo, hi), box_qp_active_set(H, g, lo, hi, np.zeros((1, 3))),
                       box_qp_active_set(H, g, lo, hi, np.array([[1.0, 0.3, 0.0]]))):
        np.testing.assert_allclose(x, [[1.0, -0.5, 0.0]], atol=1e-12)
        assert free.tolist() == [[False, True, False]]
    rng = np.random.default_rng(0)
    A = rng.normal(size=(200, 3, 3))
    H = A @ np.swapaxes(A, 1, 2) + 0.1 * np.eye(3)
    g = 3 * rng.normal(size=(200, 3))
    lo, hi = -rng.uniform(0, 1, (200, 3)), rng.uniform(0, 1, (200, 3))
    xe, _, _ = box_qp_enum(H, g, lo, hi)
    xn, _, _ = box_qp(H, g, lo, hi, iterations=200)
    obj = lambda x: 0.5 * np.einsum("bi,bij,bj->b", x, H, x) + np.einsum("bi,bi->b", g, x)  # noqa: E731
    assert np.all(obj(xe) <= obj(xn) + 1e-10)  # the enumeration is the exact optimum
    xa, _, _ = box_qp_active_set(H, g, lo, hi, xe + 0.01 * rng.normal(size=xe.shape))
    np.testing.assert_allclose(xa, xe, atol=1e-10)


def test_failed_states_are_logged_retried_and_never_kept(caplog):
    # a 0.3 s horizon: states far from upright cannot reach the goal; they must be retried with
    # other starts, logged, counted as failures and replaced by further initial states
    import logging

    from esrl.trajopt.sampler import CollectTargets, collect

    env = pendulum()
    cfg = TrajOptConfig(horizon_max=15, n_starts=2, retries=1, horizon_search="none", batch_states=4,
                        retry_starts=["bang", "smooth"], solver=SolverConfig(max_iterations=60, max_outer=5))
    with caplog.at_level(logging.INFO, logger="esrl.trajopt"):
        ds = collect(env, cfg, CollectTargets(15, 1, 15, 1), seed=0, max_initial_states=40)
    assert len(ds.failed_status) >= 1 and "ok" not in set(ds.failed_status.tolist())
    assert "retrying with new starts" in caplog.text and "failed after 2 attempts" in caplog.text
    # every kept trajectory is a true, verified trajectory to the goal
    np.testing.assert_allclose(env.step(ds.states, ds.actions), ds.next_states, atol=1e-12)
    assert np.all(np.abs(env.state_difference(ds.traj_final, env.goal)) / (env.state_high - env.state_low) <= 1e-3)
    for x in ds.failed_x0:
        assert not np.any(np.all(ds.traj_x0 == x, axis=1))


def test_batched_lqr_rollouts_match_single_rollouts():
    # the goal-LQR starts / continuations of a batch are row for row the single-state rollouts,
    # bit for bit (any length of the given controls, shorter or longer than N)
    from esrl.trajopt.starts import lqr_rollout, lqr_rollouts

    env = pendulum()
    p = Problem(env, 40)
    rng = np.random.default_rng(3)
    x0s = rng.uniform([-np.pi, -5.0], [np.pi, 5.0], size=(4, 2))
    Us = [np.zeros((0, 1)), rng.uniform(-2, 2, (7, 1)), rng.uniform(-2, 2, (40, 1)), rng.uniform(-2, 2, (55, 1))]
    both = lqr_rollouts(env, p, x0s, 40, Us)
    for j in range(4):
        np.testing.assert_array_equal(both[j], lqr_rollout(env, p, x0s[j], 40, Us[j]))
    np.testing.assert_array_equal(lqr_rollouts(env, p, x0s, 40)[1], lqr_rollout(env, p, x0s[1], 40))
    assert np.all(np.abs(both) <= 2.0)
    # multi_start precomputes the lqr starts only where initial_guesses would include one
    from esrl.trajopt.starts import lqr_start_used

    assert lqr_start_used(env, 8, ["zero", "lqr", "bang"]) and lqr_start_used(env, 1, ["lqr"])
    assert not lqr_start_used(env, 1, ["zero", "lqr"]) and not lqr_start_used(env, 8, ["bang", "smooth"])


def test_continuation_tolerances():
    from esrl.trajopt.horizon import continuation_config

    cfg = TrajOptConfig(continuation_tol=1e-5, continuation_tol_early=1e-4)
    c = continuation_config(cfg)
    assert (c.solver.tol, c.solver.tol_early) == (1e-5, 1e-4) and cfg.solver.tol == 1e-7
    assert c.prune_factor == 1.01 and cfg.prune_factor == 1.5
    off = TrajOptConfig(continuation_tol=0, continuation_tol_early=0, continuation_prune_factor=0,
                        continuation_stall_updates=0)
    assert continuation_config(off) == off
    with pytest.raises(esrl.ConfigError, match="continuation_tol"):
        TrajOptConfig(continuation_tol=-1.0)
    with pytest.raises(esrl.ConfigError, match="continuation_prune_factor"):
        TrajOptConfig(continuation_prune_factor=0.5)
    # the looser continuation only seeds the N_max solve: the swing-up optimum is unchanged
    env = pendulum()
    x0 = np.array([[np.pi, 0.0]])
    runs = [optimize(env, x0, TrajOptConfig(horizon_max=150, n_starts=6, horizon_search="none", **kw),
                     np.random.default_rng(0), search=False)[0]
            for kw in ({}, dict(continuation_tol=0, continuation_tol_early=0, continuation_prune_factor=0,
                                continuation_stall_updates=0))]
    assert all(t.ok for t in runs)
    np.testing.assert_allclose(runs[0].cost, runs[1].cost, rtol=1e-6)


def test_stall_updates_give_up_infeasible_horizons_early():
    from esrl.trajopt.horizon import continuation_config

    env = pendulum()
    x0 = np.array([[np.pi, 0.0]] * 3)
    rng = np.random.default_rng(0)
    runs = {}
    for N in (30, 68):  # from hanging: 30 steps cannot reach the top, 68 can
        p = Problem(env, N)
        U0 = initial_guesses(env, N, 3, ["zero", "lqr", "bang"], rng, problem=p, x0=x0[0])
        runs[N] = [solve(p, x0, U0, SolverConfig(tol=1e-5, stall_updates=s)) for s in (0, 2)]
    off, on = runs[30]
    assert np.all(off.status == "goal_not_reached") and np.all(on.status == "goal_not_reached")
    assert np.all(on.outer < off.outer) and np.all(on.iterations < off.iterations)
    assert np.all(on.outer <= off.outer - 3)  # the last tenfold rho increases changed nothing
    np.testing.assert_allclose(on.goal_error, off.goal_error, rtol=0.05)  # the same infeasible point
    off, on = runs[68]
    assert on.ok.any()
    np.testing.assert_array_equal(on.status, off.status)
    np.testing.assert_array_equal(on.cost, off.cost)  # feasible: never stalled, bit for bit
    assert continuation_config(TrajOptConfig()).solver.stall_updates == 2
    assert continuation_config(TrajOptConfig(continuation_stall_updates=0)).solver.stall_updates == 0
    with pytest.raises(esrl.ConfigError, match="solver.stall_updates = -1 is invalid"):
        SolverConfig(stall_updates=-1)
    with pytest.raises(esrl.ConfigError, match="continuation_stall_updates = 1.5 is invalid"):
        TrajOptConfig(continuation_stall_updates=1.5)
