"""Every metric on hand-made trajectories with hand-derived numbers."""
import math

import numpy as np
import pytest

from esrl.evaluation import metrics as M
from esrl.io import read_json, write_json_atomic


# --- returns ---------------------------------------------------------------------------------
def test_returns_mean_median():
    rewards = np.array([[-1.0, -2.0, -3.0], [-0.5, -0.5, 0.0], [-4.0, 0.0, 0.0]])
    ret = M.trajectory_return(rewards)
    np.testing.assert_array_equal(ret, [-6.0, -1.0, -4.0])
    assert M.trajectory_return(rewards[0]) == -6.0
    assert M.mean_return(ret) == pytest.approx(-11.0 / 3.0)
    assert M.median_return(ret) == -4.0


# --- distances -------------------------------------------------------------------------------
def test_final_distance_scaled(box_env):
    # box [0,2] x [-1,1] x [0,10], goal (1, 0, 5): diff (0.5, -0.5, 2.5) scaled by (2, 2, 10)
    # -> (0.25, -0.25, 0.25): norm = sqrt(3 * 0.0625) = 0.25 * sqrt(3)
    d = M.final_distance(box_env, np.array([1.5, -0.5, 7.5]))
    assert d == pytest.approx(0.25 * math.sqrt(3.0), rel=1e-15)
    batch = M.final_distance(box_env, np.array([[1.5, -0.5, 7.5], [1.0, 0.0, 5.0]]))
    np.testing.assert_allclose(batch, [0.25 * math.sqrt(3.0), 0.0], rtol=1e-15)


def test_final_distance_wraps_angle_short_way(angle_env):
    # across the seam: goal pi - 0.05 and state -pi + 0.05 are 0.1 apart the short way round
    angle_env.goal = np.array([np.pi - 0.05, 0.0])
    d = M.final_distance(angle_env, np.array([-np.pi + 0.05, 0.0]))
    assert d == pytest.approx(0.1 / (2 * np.pi), rel=1e-9)
    # unwrapped scaling would give (2 pi - 0.1) / (2 pi), almost 1
    assert d < 0.02


def test_position_distance_uses_position_dims_unscaled(box_env, angle_env):
    # box: dims (0, 1) only: diff (0.3, 0.4) -> 0.5; the h dim (off by 5) is ignored
    assert M.position_distance(box_env, np.array([1.3, 0.4, 0.0])) == pytest.approx(0.5, rel=1e-15)
    # pendulum-like: the angle only (velocity ignored), short way round
    assert M.position_distance(angle_env, np.array([np.pi - 0.2, 9.0])) == pytest.approx(np.pi - 0.2)
    assert M.position_distance(angle_env, np.array([-0.2 + 2 * np.pi, 9.0])) == pytest.approx(0.2)


def test_position_distance_without_position_dims_uses_all(linear_env):
    assert linear_env.position_dims == ()
    assert M.position_distance(linear_env, np.array([-0.75])) == 0.75


# --- success ---------------------------------------------------------------------------------
def test_success_band_boundary(linear_env):
    # range [-1, 1]: band 0.05 * 2 = 0.1 exactly; goal 0
    inside = np.full((30, 1), 0.1)
    assert M.success(linear_env, inside) is True
    outside = inside.copy()
    outside[-1, 0] = np.nextafter(0.1, 1.0)
    assert M.success(linear_env, outside) is False
    assert M.success(linear_env, -inside) is True


def test_success_last_25_states_only(linear_env):
    T1 = 40
    s = np.zeros((T1, 1))
    s[: T1 - 25, 0] = 0.9          # far away before the last 25 states: irrelevant
    assert M.success(linear_env, s) is True
    s[T1 - 25, 0] = 0.2            # the 25th state from the end is out: failure
    assert M.success(linear_env, s) is False
    s[T1 - 25, 0] = 0.0
    s[T1 - 26, 0] = 0.2            # the 26th from the end does not count
    assert M.success(linear_env, s) is True


def test_success_needs_25_states_and_all_dims(box_env, linear_env):
    assert M.success(linear_env, np.zeros((24, 1))) is False
    assert M.success(linear_env, np.zeros((25, 1))) is True
    # box bands: 0.1, 0.1, 0.5 around (1, 0, 5)
    ok = np.tile([1.09, -0.1, 5.5], (25, 1))  # 1.1 - 1 > 0.1 in floats
    assert M.success(box_env, ok) is True
    bad = ok.copy()
    bad[:, 2] = 5.6                # only the third dim leaves its band
    assert M.success(box_env, bad) is False
    batch = np.stack([ok, bad])
    np.testing.assert_array_equal(M.success(box_env, batch), [True, False])
    assert M.success_rate([True, False, True, True]) == 0.75


def test_success_checks_only_the_success_dims(box_env):
    # box bands: 0.1, 0.1, 0.5 around (1, 0, 5); the third dim far out of its band
    s = np.tile([1.09, -0.1, 9.0], (25, 1))
    assert M.success(box_env, s) is False
    box_env.success_dims = (0, 1)
    assert M.success(box_env, s) is True
    s[3, 1] = 0.11                 # one of the 25 states leaves the band of a checked dim
    assert M.success(box_env, s) is False


def test_drone_success_is_the_strike_position():
    import esrl

    env = esrl.make("env", "drone")
    assert env.success_dims == (0, 1, 2)
    # a drone frozen on the ground 0.1 m from [1, 1] with its impact velocity and tilt: bands are
    # 0.2 m in x, y (span 4 m) and 0.1 m in z (span 2 m); velocity 2 m/s >> 0.2 m/s, angle 0.5 rad
    hit = np.zeros(12)
    hit[:3] = [1.1, 0.9, 0.0]
    hit[3], hit[8] = 0.5, 2.0
    states = np.tile(hit, (25, 1))
    assert M.success(env, states) is True
    env.success_dims = tuple(range(12))  # the full-state reading
    assert M.success(env, states) is False
    env.success_dims = (0, 1, 2)
    states[:, 0] = 1.21                  # 0.21 m off in x: outside the 0.2 m band
    assert M.success(env, states) is False


def test_success_wrapped_angle(angle_env):
    # band for alpha: 0.05 * 2 pi = 0.314..; goal at the seam, pi - 0.1: states at -pi + 0.1
    # are 0.2 away the short way round (inside)
    angle_env.goal = np.array([np.pi - 0.1, 0.0])
    s = np.tile([-np.pi + 0.1, 0.0], (25, 1))
    assert M.success(angle_env, s) is True
    s[:, 0] = -np.pi + 0.3         # 0.4 away > 0.314: out
    assert M.success(angle_env, s) is False


# --- ratios ----------------------------------------------------------------------------------
def test_performance_ratio_hand_numbers():
    baseline = [-10.0, -4.0, -6.0]
    alg = [-5.0, -8.0, -6.0]
    # ratios 2, 0.5, 1 -> mean 3.5 / 3 -> 116.666..%
    assert M.performance_ratio(baseline, alg) == pytest.approx(350.0 / 3.0)
    assert M.performance_ratio(baseline, baseline) == pytest.approx(100.0)


def test_performance_ratio_zero_returns():
    # 0/0 = 1 (both perfect); -3/0 = inf (the algorithm reached the best possible return)
    assert M.performance_ratio([0.0, -2.0], [0.0, -1.0]) == pytest.approx(150.0)
    assert M.performance_ratio([-3.0, -2.0], [0.0, -1.0]) == math.inf
    np.testing.assert_array_equal(M.safe_ratio([0.0, -3.0, -2.0], [0.0, 0.0, -4.0]), [1.0, np.inf, 0.5])


def test_performance_ratio_pairs_must_match():
    with pytest.raises(ValueError, match="paired"):
        M.performance_ratio([-1.0, -2.0], [-1.0])


def test_runtime_ratio_hand_numbers():
    # t_alg / t_baseline: 2/1, 1/4 -> mean 1.125 -> 112.5 %
    assert M.runtime_ratio([1.0, 4.0], [2.0, 1.0]) == pytest.approx(112.5)
    assert M.runtime_ratio([0.0], [0.0]) == 100.0


def test_optimality():
    assert M.optimality([-2.0, -4.0], None) is None
    # R^o / R: -1/-2 = 0.5, -4/-4 = 1 -> 50 %, 100 %
    np.testing.assert_allclose(M.optimality([-2.0, -4.0], [-1.0, -4.0]), [50.0, 100.0])


# --- summary ---------------------------------------------------------------------------------
def test_summarize_hand_made(box_env, tmp_path):
    goal = np.array([1.0, 0.0, 5.0])
    s1 = np.tile(goal, (30, 1))                       # at the goal throughout: success, D = 0
    s2 = np.tile([1.3, 0.4, 5.0], (30, 1))            # off by (0.3, 0.4, 0)
    states = np.stack([s1, s2])
    rewards = np.array([[-1.0] * 29, [-2.0] * 29])
    out = M.summarize(box_env, states, rewards, runtimes=[0.5, 1.5],
                      baseline_returns=[-29.0, -29.0], baseline_runtimes=[1.0, 1.0],
                      reference_returns=[-14.5, -29.0])
    per, agg = out["per_trajectory"], out["aggregate"]
    assert per["return"] == [-29.0, -58.0]
    assert per["success"] == [True, False]
    assert per["position_distance"] == pytest.approx([0.0, 0.5])
    assert per["final_distance"] == pytest.approx([0.0, math.hypot(0.15, 0.2)])
    assert per["optimality_percent"] == pytest.approx([50.0, 50.0])
    assert agg["mean_return"] == -43.5 and agg["median_return"] == -43.5
    assert agg["success_percent"] == 50.0 and agg["n_success"] == 1
    assert agg["P_alg_percent"] == pytest.approx(75.0)   # (1 + 0.5) / 2
    assert agg["T_alg_percent"] == pytest.approx(100.0)  # (0.5 + 1.5) / 2
    assert agg["mean_position_distance"] == pytest.approx(0.25)
    assert agg["total_runtime_s"] == 2.0
    # JSON-ready, including an infinite P_alg
    out2 = M.summarize(box_env, states, np.zeros((2, 29)), baseline_returns=[-1.0, -1.0])
    assert out2["aggregate"]["P_alg_percent"] == math.inf
    write_json_atomic(tmp_path / "metrics.json", out2)
    assert read_json(tmp_path / "metrics.json")["aggregate"]["P_alg_percent"] == math.inf
    assert '"Infinity"' in (tmp_path / "metrics.json").read_text()


def test_failed_reference_is_left_out_of_the_optimality_aggregates(box_env):
    """A reference optimisation that failed (R^o = NaN) gives O_t = NaN for that trajectory only;
    O_m (mean and median) is taken over the others, and is None when no O_t is defined."""
    states = np.tile([1.0, 0.0, 5.0], (3, 30, 1))
    rewards = np.array([[-1.0] * 29, [-2.0] * 29, [-4.0] * 29])  # returns -29, -58, -116
    out = M.summarize(box_env, states, rewards, reference_returns=[-29.0, float("nan"), -58.0])
    per, agg = out["per_trajectory"], out["aggregate"]
    assert per["optimality_percent"][0] == pytest.approx(100.0) and math.isnan(per["optimality_percent"][1])
    assert agg["mean_optimality_percent"] == pytest.approx(75.0)   # (100 + 50) / 2
    assert agg["median_optimality_percent"] == pytest.approx(75.0)
    none = M.summarize(box_env, states, rewards, reference_returns=[float("nan")] * 3)["aggregate"]
    assert none["mean_optimality_percent"] is None and none["median_optimality_percent"] is None


def test_summarize_variable_lengths(linear_env):
    states = [np.zeros((26, 1)), np.zeros((10, 1))]
    rewards = [np.full(25, -1.0), np.full(9, -1.0)]
    out = M.summarize(linear_env, states, rewards)
    assert out["per_trajectory"]["success"] == [True, False]
    assert out["per_trajectory"]["steps"] == [25, 9]
    assert out["aggregate"]["P_alg_percent"] is None
