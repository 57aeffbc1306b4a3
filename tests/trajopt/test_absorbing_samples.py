"""Fit data with the env's absorbing states (learner.absorbing_samples; beyond the thesis)."""
import numpy as np
import pytest

import esrl
from esrl import ConfigError
from esrl.learners.trajopt import TrajOptLearner, TrajOptLearnerConfig
from esrl.trajopt.sampler import TrajectoryDataset, quasi_random_states

GAMMA = 0.99


def drone_dataset(env, gamma=GAMMA):
    """Two short airborne 'trajectories' (train, test) of the drone; the values are arbitrary."""
    rng = np.random.default_rng(0)
    S = quasi_random_states(env, 5, "sobol", 3)
    S[:, 2] = np.abs(S[:, 2]) + 0.5
    return TrajectoryDataset(
        states=S, actions=rng.uniform(-0.1, 0.1, (5, 4)), next_states=S + 0.01, rewards=-np.arange(1.0, 6.0),
        step=np.array([0, 1, 2, 0, 1]), trajectory=np.array([0, 0, 0, 1, 1]),
        traj_split=np.array([0, 1], dtype=np.int8), traj_x0=S[[0, 3]], traj_horizon=np.array([3, 2]),
        traj_cost=np.array([6.0, 9.0]), traj_final=np.zeros((2, 12)), failed_x0=np.zeros((0, 12)),
        failed_status=np.array([], dtype=str), gamma=gamma, dt=env.dt)


def test_absorbing_samples_are_crashed_states_with_their_exact_value():
    env = esrl.make("env", "drone")
    ds = drone_dataset(env)
    plain = ds.fit_data(env, support="sobol", n_support=64, seed=1)
    K = 40
    d = ds.fit_data(env, support="sobol", n_support=64, seed=1, absorbing_samples=K)
    n = len(plain.point_sets["current"])
    X, Xn = d.point_sets["current"], d.point_sets["next"]
    assert len(X) == n + K
    # the trajectory samples and everything else are unchanged
    np.testing.assert_array_equal(X[:n], plain.point_sets["current"])
    np.testing.assert_array_equal(d.arrays["target"][:n], plain.arrays["target"])
    np.testing.assert_array_equal(d.point_sets["support"], plain.point_sets["support"])
    np.testing.assert_array_equal(d.point_sets["test"], plain.point_sets["test"])
    Xa = X[n:]
    assert np.all(env.frozen(Xa)) and np.all(Xa[:, 2] == 0.0)
    np.testing.assert_array_equal(Xn[n:], Xa)
    np.testing.assert_array_equal(d.arrays["action"][n:], 0.0)  # the drone's goal action
    r = env.reward(Xa, np.zeros((K, 4)), Xa)
    np.testing.assert_allclose(d.arrays["reward"][n:], r, rtol=1e-15)
    np.testing.assert_allclose(d.arrays["target"][n:], r / (1 - GAMMA), rtol=1e-12)
    # Bellman-consistent: V = rho + gamma V on a state that maps to itself
    np.testing.assert_allclose(d.arrays["target"][n:], r + GAMMA * d.arrays["target"][n:], rtol=1e-12)
    # spread over the box (not the support points: those come first in the same sequence)
    assert np.ptp(Xa[:, 0]) > 3.0 and np.ptp(Xa[:, 1]) > 3.0
    sup = d.point_sets["support"]
    assert not np.any(np.all(np.isclose(Xa[:, None, [0, 1]], sup[None, :, [0, 1]]), axis=2))


def test_absorbing_samples_are_refused_where_they_make_no_sense():
    with pytest.raises(ConfigError, match="absorbing_samples"):
        TrajOptLearnerConfig(absorbing_samples=10, gamma=1.0)
    with pytest.raises(ConfigError, match="absorbing_samples"):
        TrajOptLearnerConfig(absorbing_samples=-1)
    learner = TrajOptLearner(TrajOptLearnerConfig(absorbing_samples=10))
    with pytest.raises(ConfigError, match="no absorbing states"):
        learner.check_env(esrl.make("env", "pendulum"))
    learner.check_env(esrl.make("env", "drone"))
    # the sampled trajectories do not depend on it: a cached data set serves every setting
    assert "absorbing_samples" in TrajOptLearner.cache_key_excludes


def test_drone_to_absorbing_puts_states_on_the_ground():
    env = esrl.make("env", "drone")
    X = quasi_random_states(env, 8, "sobol", 0)
    A = env.to_absorbing(X)
    assert np.all(env.frozen(A)) and not np.all(env.frozen(X))
    np.testing.assert_array_equal(np.delete(A, 2, axis=1), np.delete(X, 2, axis=1))
    assert esrl.make("env", "pendulum").to_absorbing(X[:, :2]) is None
