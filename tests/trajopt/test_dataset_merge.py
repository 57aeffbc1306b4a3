"""TrajectoryDataset.merged: one data set followed by another's trajectories (on-policy aggregation)."""
import numpy as np
import pytest

import esrl
from esrl.trajopt.sampler import TrajectoryDataset

from tests.trajopt.test_absorbing_samples import drone_dataset


def test_merged_keeps_every_trajectory_with_its_split_and_returns():
    env = esrl.make("env", "drone")
    a = drone_dataset(env)
    b = drone_dataset(env)
    b.traj_split = np.array([0, 0], dtype=np.int8)  # both of b's trajectories go to the training split
    b.rewards = b.rewards * 10.0
    b.failed_x0, b.failed_status = np.ones((1, 12)), np.array(["goal_not_reached"])
    m = a.merged(b)
    assert m.n_trajectories("train") == 3 and m.n_trajectories("test") == 1
    assert m.n_samples("train") == 3 + 5 and m.n_samples("test") == 2
    # b's samples point at b's trajectories, shifted past a's two
    np.testing.assert_array_equal(m.trajectory, [0, 0, 0, 1, 1, 2, 2, 2, 3, 3])
    np.testing.assert_array_equal(m.traj_horizon, [3, 2, 3, 2])
    # returns-to-go are computed per trajectory: b's part equals b's own, scaled rewards and all
    np.testing.assert_allclose(m.returns_to_go()[5:], b.returns_to_go(), rtol=1e-15)
    np.testing.assert_allclose(m.returns_to_go()[:5], a.returns_to_go(), rtol=1e-15)
    # hand-derived: trajectory 2 has rewards -10, -20, -30 at gamma 0.99
    g = a.gamma
    assert m.returns_to_go()[5] == pytest.approx(-10 - 20 * g - 30 * g * g, rel=1e-14)
    assert list(m.failed_status) == ["goal_not_reached"]
    # the fit data sees the added training samples, and the test points are a's only
    fd = m.fit_data(env, n_support=8)
    assert len(fd.point_sets["current"]) == 8
    np.testing.assert_array_equal(fd.point_sets["test"], a.fit_data(env, n_support=8).point_sets["test"])


def test_merged_refuses_data_of_another_step_or_discount():
    env = esrl.make("env", "drone")
    a = drone_dataset(env)
    with pytest.raises(ValueError, match="gamma"):
        a.merged(drone_dataset(env, gamma=0.9))
    b = drone_dataset(env)
    b.dt = 0.02
    with pytest.raises(ValueError, match="dt"):
        a.merged(b)
