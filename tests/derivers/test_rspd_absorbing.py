"""RSPD with ``absorbing``: plans end at their first predicted crash, valued exactly
(esrl.models.absorbing.AbsorbingV), against hand-rolled sums and central differences."""
import numpy as np
import pytest

import esrl
from esrl import ConfigError
from esrl.derivers.model_step import ModelStep
from esrl.derivers.rspd import RSPDConfig, absorbed_lengths, plan_rollout, plan_value, plan_value_and_grad
from esrl.models.absorbing import AbsorbingV
from presets import compose_experiment
from quadratic_v import QuadV

GAMMA = 0.99


@pytest.fixture(scope="module")
def drone():
    env = esrl.make("env", "drone")
    V = QuadV(np.diag([10.0, 10.0, 10.0] + [1.0] * 9), env.goal)
    return env, V


def falling_states(env):
    """Three drones 4-15 cm above the ground, level-ish, falling at 1-1.5 m/s."""
    X = np.zeros((3, 12))
    X[:, 0:2] = [[0.3, -0.5], [1.2, 0.8], [-1.0, 1.5]]
    X[:, 2] = [0.04, 0.08, 0.15]
    X[:, 3:6] = [[0.1, -0.05, 0.2], [0.0, 0.1, -0.1], [-0.1, 0.0, 0.0]]
    X[:, 8] = [1.5, 1.2, 1.0]  # w > 0 is down in the body frame (NED)
    return X


def test_absorbing_value_hand_values_and_gradient(drone):
    env, V = drone
    ms = ModelStep(env, "euler")
    A = AbsorbingV(V, env, ms.reward_gradients, GAMMA)
    X = falling_states(env)
    X[1, 2] = -0.01  # crashed
    X[2, 2] = 0.0    # on the ground counts as crashed (env.frozen: z <= 0)
    v = A.value(X)
    u0 = np.zeros((1, 4))
    assert v[0] == pytest.approx(V.value(X[:1])[0], rel=1e-15)
    for b in (1, 2):
        r = env.reward(X[b:b + 1], u0, X[b:b + 1])[0]
        assert v[b] == pytest.approx(r / (1 - GAMMA), rel=1e-12)
    # gradient on the crashed row against central differences of rho(x, u0, x) / (1 - gamma),
    # every dim except the height (a step in z could leave the frozen set)
    vv, g = A.value_and_grad(X)
    np.testing.assert_array_equal(vv, v)
    x = X[1:2]
    for d in [0, 1, 3, 6, 8, 11]:
        e = 1e-6
        xp, xm = x.copy(), x.copy()
        xp[0, d] += e
        xm[0, d] -= e
        fd = (A.value(xp)[0] - A.value(xm)[0]) / (2 * e)
        assert g[1, d] == pytest.approx(fd, rel=1e-6, abs=1e-6)
    np.testing.assert_allclose(g[0], V.grad(X[:1])[0], rtol=1e-14)
    with pytest.raises(ConfigError, match="gamma"):
        AbsorbingV(V, env, ms.reward_gradients, 1.0)


@pytest.mark.parametrize("method", ["euler", "rk4"])
def test_plan_ends_at_the_first_predicted_crash(drone, method):
    env, V = drone
    ms = ModelStep(env, method)
    A = AbsorbingV(V, env, ms.reward_gradients, GAMMA)
    X0 = falling_states(env)
    H, m = 12, 4
    P = np.zeros((3, H, m))
    P[:, :, 0] = [[0.0], [0.5], [5.0]]  # little thrust: rows 0, 1 crash; row 2 climbs away at full thrust
    L = np.full(3, H)
    pw = 0.05
    J = plan_value(ms, A, GAMMA, X0, P, L, pw, frozen=env.frozen)
    for b in range(3):  # by hand: step the smooth model until the height drops to <= 0
        x, ref, k = X0[b:b + 1], 0.0, 0
        while k < H:
            xn = ms.step(x, P[b:b + 1, k])
            r = ms.reward(x, P[b:b + 1, k], xn)[0]
            k += 1
            if xn[0, 2] <= 0 or k == H:
                if xn[0, 2] <= 0:
                    tail = env.reward(xn, np.zeros((1, 4)), xn)[0] / (1 - GAMMA)
                    assert b in (0, 1) and k < H  # the test is not vacuous
                else:
                    tail = V.value(xn)[0]
                    assert b == 2
                ref += r + GAMMA * tail
                break
            ref += pw * r
            x = xn
        assert J[b] == pytest.approx(ref, rel=1e-12)
    # without the freeze the same plans run to H and are valued by V throughout
    J_smooth = plan_value(ms, V, GAMMA, X0, P, L, pw)
    assert J_smooth[2] == pytest.approx(J[2], rel=1e-14)
    assert abs(J_smooth[0] - J[0]) > 1.0


def test_absorbing_adjoint_vs_central_differences(drone):
    env, V = drone
    ms = ModelStep(env, "euler")
    A = AbsorbingV(V, env, ms.reward_gradients, GAMMA)
    X0 = falling_states(env)
    H, m = 8, 4
    rng = np.random.default_rng(5)
    lo, hi = env.action_low, env.action_high
    P = rng.uniform(lo + 0.3 * (hi - lo), hi - 0.3 * (hi - lo), size=(3, H, m))
    P[:2, :, 0] = 0.2  # rows 0, 1 crash within the plan, row 2 may or may not
    L = np.array([8, 8, 6])
    xs = plan_rollout(ms, X0, P, L, False)[0]
    Lc = absorbed_lengths(env.frozen, xs, L)
    assert Lc[0] < 8 and Lc[1] < 8
    J, G = plan_value_and_grad(ms, A, GAMMA, X0, P, L, 0.05, frozen=env.frozen)
    np.testing.assert_allclose(J, plan_value(ms, A, GAMMA, X0, P, L, 0.05, frozen=env.frozen), rtol=1e-13)
    # actions after the crash do not matter
    for b in range(3):
        assert np.all(G[b, Lc[b]:] == 0)
    G_fd = np.zeros_like(P)
    e = 1e-6
    for k in range(H):
        for j in range(m):
            s = e * (hi[j] - lo[j])
            Pp, Pm = P.copy(), P.copy()
            Pp[:, k, j] += s
            Pm[:, k, j] -= s
            G_fd[:, k, j] = (plan_value(ms, A, GAMMA, X0, Pp, L, 0.05, frozen=env.frozen)
                             - plan_value(ms, A, GAMMA, X0, Pm, L, 0.05, frozen=env.frozen)) / (2 * s)
    np.testing.assert_allclose(G, G_fd, rtol=1e-5, atol=1e-5 * np.abs(G_fd).max())


def test_absorbing_is_a_no_op_without_absorbing_states():
    env = esrl.make("env", "pendulum")
    V = QuadV(np.diag([5.0, 0.1]), env.goal, wrap=[0])
    ms = ModelStep(env, "rk4")
    A = AbsorbingV(V, env, ms.reward_gradients, GAMMA)
    X0 = env.sample_initial_states(4, 0)
    P = np.random.default_rng(1).uniform(-2, 2, size=(4, 6, 1))
    L = np.full(4, 6)
    J1, G1 = plan_value_and_grad(ms, A, GAMMA, X0, P, L, 0.01, frozen=env.frozen)
    J0, G0 = plan_value_and_grad(ms, V, GAMMA, X0, P, L, 0.01)
    np.testing.assert_array_equal(J1, J0)
    np.testing.assert_array_equal(G1, G0)


def test_absorbing_config():
    with pytest.raises(ConfigError, match="absorbing"):
        RSPDConfig(absorbing=True, gamma=1.0)
    RSPDConfig(absorbing=True, gamma=0.99)


def test_crash_aware_drone_preset_composes_into_a_valid_run():
    """experiment=table5_7_crash_aware: Table 5.7's sweep with session 9/10's best setting on top."""
    from hydra import compose, initialize_config_module
    from hydra.core.global_hydra import GlobalHydra
    from omegaconf import OmegaConf

    from esrl.pipeline import prepare
    from esrl.schema import register_schema

    register_schema()
    esrl.registry.load_all_plugins()
    GlobalHydra.instance().clear()
    with initialize_config_module(config_module="esrl.conf", version_base="1.3"):
        h = compose("config", overrides=["experiment=table5_7_crash_aware"], return_hydra_config=True)
        c = compose("config", overrides=["experiment=table5_7_crash_aware"])
    GlobalHydra.instance().clear()
    assert str(h.hydra.sweeper.params.replicate) == "range(0,15)"
    OmegaConf.resolve(c)
    assert c.env.name == "drone" and c.learner.n_train_trajectories == 15  # Table 5.6 otherwise
    assert c.learner.gamma == c.deriver.gamma == 0.99 and c.learner.absorbing_samples == 500
    assert c.fitter.base_config.coef_bound is None
    assert (c.deriver.model, c.deriver.iterations, c.deriver.absorbing) == ("rk4", 1000, True)
    p = prepare(c)
    assert p.deriver.config.min_model_horizon == 32 and list(p.deriver.config.state_penalty_dims) == [3, 4, 5]


def test_absorbing_steps_counts_the_frozen_reward_that_many_times(drone):
    """absorbing_steps = n values a crashed state rho(x, u0, x) * n (gamma no longer enters), and
    RSPD's view of V uses it; a plan that crashes at its first step then scores
    rho(x0, u1, x1) + gamma n rho(x1, u0, x1) (path_weight 0: last step only)."""
    env, V = drone
    ms = ModelStep(env, "euler")
    X = falling_states(env)
    X[1, 2] = -0.01
    A = AbsorbingV(V, env, ms.reward_gradients, GAMMA, steps=250)
    r = env.reward(X[1:2], np.zeros((1, 4)), X[1:2])[0]
    assert A.value(X)[1] == pytest.approx(250 * r, rel=1e-12)
    assert A.value(X)[0] == pytest.approx(V.value(X[:1])[0], rel=1e-15)
    assert AbsorbingV(V, env, ms.reward_gradients, 1.0, steps=10).value(X)[1] == pytest.approx(10 * r, rel=1e-12)
    d = esrl.make("deriver", "rspd", horizon=3, gamma=GAMMA, absorbing=True, absorbing_steps=250, model="euler",
                  path_weight=0.0)
    d.bind(env, V)
    x0 = falling_states(env)[:1]
    x0[0, 8] = 30.0  # falling at 30 m/s from 4 cm: on the ground after the first step
    u = np.zeros((1, 3, 4))
    x1 = ms.step(x0, u[:, 0])
    assert env.frozen(x1)[0]
    want = ms.reward(x0, u[:, 0], x1)[0] + GAMMA * 250 * env.reward(x1, np.zeros((1, 4)), x1)[0]
    assert d.objective(x0, u)[0][0] == pytest.approx(want, rel=1e-12)


@pytest.mark.parametrize("bad", [0, -5.0, float("inf")])
def test_absorbing_steps_is_validated(bad):
    with pytest.raises(ConfigError, match=rf"absorbing_steps = {bad} is invalid: must be a finite number > 0"):
        RSPDConfig(absorbing=True, gamma=0.99, absorbing_steps=bad)


def test_rollout_drone_preset_composes_into_a_valid_run():
    """experiment=table5_7_rollout: the crash-aware preset with session 13's RSPD settings on top."""
    from esrl.pipeline import prepare

    c = compose_experiment("table5_7_rollout")
    assert c.learner.gamma == c.deriver.gamma == 0.99 and c.deriver.absorbing and c.deriver.model == "rk4"
    p = prepare(c)
    d = p.deriver.config
    assert (d.min_model_horizon, d.iterations, d.first_plan, d.rollout_horizon, d.absorbing_steps) == \
        (96, 300, "rollout", 10, 250.0)
    assert c.tag == "table5_7_rollout"
