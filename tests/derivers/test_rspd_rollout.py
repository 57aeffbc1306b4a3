"""RSPD's rollout start (first_plan = rollout, beyond the thesis): a plan built by a closed loop of
short plans on the prediction model, used where a row has no plan to continue."""
import numpy as np
import pytest

import esrl
from esrl import ConfigError
from esrl.derivers import rspd as rspd_mod
from esrl.derivers.rspd import plan_value
from test_rspd import env_and_v, states


def test_rollout_of_one_step_plans_is_the_greedy_closed_loop():
    """With rollout_horizon 1 each action maximises rho(x, u, f(x, u)) + gamma V(f(x, u)) over the
    action box (concave in u here: the Euler step is affine in the torque, V quadratic), checked
    against a grid of 4001 torques; the states follow the prediction model."""
    env, V = env_and_v("pendulum")
    d = esrl.make("deriver", "rspd", horizon=6, rollout_horizon=1, first_plan="rollout", gamma=0.9,
                  iterations=60, model="euler", path_weight=0.0)
    d.bind(env, V)
    X = states(env, "pendulum", 3, 5)
    plan = d.rollout_plan(X)
    assert plan.shape == (3, 6, 1)
    grid = np.linspace(env.action_low[0], env.action_high[0], 4001)
    x = X.copy()
    for k in range(6):
        for i in range(3):
            J_grid = plan_value(d.ms, V, 0.9, np.repeat(x[i:i + 1], len(grid), 0), grid[:, None, None],
                                np.ones(len(grid), dtype=np.int64))
            J_u = plan_value(d.ms, V, 0.9, x[i:i + 1], plan[i:i + 1, k:k + 1], np.ones(1, dtype=np.int64))[0]
            assert J_u >= J_grid.max() - 1e-7 * abs(J_grid.max())
        x = d.ms.step(x, plan[:, k])
    # not a trivial plan: the pendulum states were not all at rest at the goal
    assert np.ptp(plan) > 0.1


def test_rollout_start_is_deterministic_and_per_row():
    env, V = env_and_v("drone")
    d = esrl.make("deriver", "rspd", horizon=5, rollout_horizon=3, first_plan="rollout", gamma=0.99,
                  iterations=10, model="rk4")
    d.bind(env, V)
    X = states(env, "drone", 3, 2)
    P = d.rollout_plan(X)
    np.testing.assert_array_equal(P, d.rollout_plan(X))
    for i in range(3):
        np.testing.assert_allclose(d.rollout_plan(X[i:i + 1])[0], P[i], rtol=1e-10, atol=1e-12)
    assert np.all(P >= env.action_low) and np.all(P <= env.action_high)


def test_rollout_plan_is_the_start_of_rows_without_a_plan():
    env, V = env_and_v("drone")
    d = esrl.make("deriver", "rspd", horizon=6, rollout_horizon=2, first_plan="rollout", random_starts=0,
                  gamma=0.99, iterations=8, model="rk4")
    d.bind(env, V)
    X = states(env, "drone", 2, 4)
    expected = d.rollout_plan(X)
    seen, rollouts = [], []
    orig_max, orig_roll = rspd_mod.maximize_box, d.rollout_plan

    def spy(fg, U0, lo, hi, **kw):
        seen.append(np.array(U0))
        return orig_max(fg, U0, lo, hi, **kw)

    def count(Xr):
        rollouts.append(len(Xr))
        return orig_roll(Xr)

    d.rollout_plan = count
    d.reset(X)
    rspd_mod.maximize_box = spy
    try:
        U = d.act(X)
        n_first, v_first = len(seen), d.last_info["v_cand"].copy()
        d.act(env.step(X, U))
    finally:
        rspd_mod.maximize_box = orig_max
    # first decision: the only start of each row is its rollout plan (the rollout's own short-plan
    # optimisations call maximize_box through the module too, so the start is the last call)
    np.testing.assert_array_equal(seen[n_first - 1].reshape(2, 6, 4), expected)
    assert rollouts == [2]  # the second decision continues the cached plans: no new rollout
    # the optimised first plan is at least as good as the rollout it started from
    J0 = plan_value(d.ms, V, 0.99, X, expected, np.full(2, 6), d.config.path_weight)
    assert np.all(v_first >= J0 - 1e-9 * np.abs(J0))


def test_random_first_plan_is_the_thesis_path():
    """first_plan = random (the default) never builds a rollout."""
    env, V = env_and_v("pendulum")
    d = esrl.make("deriver", "rspd", horizon=4, gamma=0.9, iterations=3)
    assert d.config.first_plan == "random"
    d.bind(env, V)
    d.rollout_plan = lambda X: pytest.fail("rollout built with first_plan = random")
    X = states(env, "pendulum", 2, 1)
    d.reset(X)
    d.act(X)


@pytest.mark.parametrize("kw,match", [
    (dict(first_plan="lqr"), r"first_plan = 'lqr' is invalid: valid values are 'random', 'rollout'"),
    (dict(rollout_horizon=0), r"rollout_horizon = 0 is invalid: must be an integer >= 1"),
    (dict(rollout_horizon=2.5), r"Value '2.5' of type 'float' could not be converted to Integer"),
])
def test_rollout_config_is_validated(kw, match):
    with pytest.raises(ConfigError, match=match):
        esrl.make("deriver", "rspd", **kw)
