"""RSPD's first plans (beyond the thesis): the guide start (guide_start = true, the env's guide
controller in closed loop on the prediction model as one more start of a plan made without one to
continue) and the iteration bound of such decisions (first_iterations)."""
from contextlib import contextmanager

import numpy as np
import pytest

import esrl
from esrl import ConfigError
from esrl.derivers import rspd as rspd_mod
from presets import compose_experiment
from test_rspd import env_and_v, states


@contextmanager
def maximize_box_calls():
    """The (start plans, options) of every call of RSPD's plan optimiser inside the block."""
    calls = []
    orig = rspd_mod.maximize_box

    def spy(fg, U0, lo, hi, **kw):
        calls.append((np.array(U0), kw))
        return orig(fg, U0, lo, hi, **kw)

    rspd_mod.maximize_box = spy
    try:
        yield calls
    finally:
        rspd_mod.maximize_box = orig


def drone_rspd(**kw):
    env, V = env_and_v("drone")
    d = esrl.make("deriver", "rspd", **{**dict(horizon=6, gamma=0.99, iterations=8, model="rk4"), **kw})
    d.bind(env, V)
    return env, V, d


def test_guide_plan_is_the_guide_controller_in_closed_loop_on_the_model():
    env, _, d = drone_rspd(guide_start=True)
    X = states(env, "drone", 3, 8)
    P = d.guide_plan(X)
    assert P.shape == (3, 6, 4)
    x = X.copy()
    for k in range(6):  # independently: one row at a time, the exact RK4 step of the env
        for i in range(3):
            u = np.clip(env.guide_action(x[i:i + 1])[0], env.action_low, env.action_high)
            np.testing.assert_allclose(P[i, k], u, rtol=1e-12, atol=1e-12)
        x = env.integrate(x, P[:, k])
    assert np.ptp(P[:, :, 0]) > 0.0  # not a constant plan: the thrust follows the states


def test_guide_start_is_one_more_start_of_fresh_rows_only():
    env, _, d = drone_rspd(guide_start=True, random_starts=1)
    X = states(env, "drone", 2, 9)
    expected = d.guide_plan(X)
    d.reset(X)
    with maximize_box_calls() as calls:
        U = d.act(X)
        d.act(env.step(X, U))
    seen = [U0 for U0, _ in calls]
    # first decision: random, shifted (random: no cache), guide; the guide plans are the last start
    assert seen[0].shape == (3 * 2, 6 * 4)
    np.testing.assert_array_equal(seen[0][4:].reshape(2, 6, 4), expected)
    assert seen[1].shape == (2 * 2, 6 * 4)  # then the cached plans are continued: no guide start


def test_guide_start_never_lowers_the_first_plans_value():
    """The other starts are the same random plans (each row's stream is its own), and every row is
    optimised independently, so the best of a superset of starts scores at least as high."""
    env, _, plain = drone_rspd()
    _, _, guided = drone_rspd(guide_start=True)
    X = states(env, "drone", 4, 10)
    plain.reset(X)
    guided.reset(X)
    plain.act(X)
    guided.act(X)
    assert np.all(guided.last_info["v_cand"] >= plain.last_info["v_cand"])
    assert guided.last_info["starts"] == plain.last_info["starts"] + 1


def test_guide_start_needs_an_env_with_a_guide_controller():
    env, V = env_and_v("pendulum")
    d = esrl.make("deriver", "rspd", guide_start=True)
    with pytest.raises(ConfigError, match="guide_start.*env=pendulum"):
        d.bind(env, V)


def test_first_iterations_bound_only_decisions_with_a_fresh_row():
    env, _, d = drone_rspd(iterations=3, first_iterations=40)
    X = states(env, "drone", 2, 12)
    d.reset(X)
    with maximize_box_calls() as calls:
        U = d.act(X)
        it_first = d.last_info["iterations"].max()
        d.act(env.step(X, U))
    assert [kw["max_iter"] for _, kw in calls] == [40, 3]
    assert it_first > 3  # the first plans did use the larger bound (random starts are far from optimal)


@pytest.mark.parametrize("bad, message", [(0, "first_iterations = 0 is invalid"),
                                          (-5, "first_iterations = -5 is invalid"),
                                          (2.5, "'2.5'.*Integer")])  # 2.5: the schema (an integer field) rejects it first
def test_first_iterations_must_be_a_positive_integer(bad, message):
    with pytest.raises(ConfigError, match=message):
        esrl.make("deriver", "rspd", first_iterations=bad)


FAST = {"kp_xy": 12.0, "kd_xy": 6.0, "kp_z": 12.0, "kd_z": 7.0, "a_xy_max": 10.0}


def test_one_guide_start_per_gain_set():
    env, _, d = drone_rspd(guide_start=True, random_starts=0, guide_gains=[{}, FAST])
    X = states(env, "drone", 2, 13)
    own, fast = d.guide_plan(X), d.guide_plan(X, FAST)
    assert np.abs(own - fast).max() > 1e-3  # the gains matter
    np.testing.assert_array_equal(own, d.guide_plan(X, {}))
    d.reset(X)
    with maximize_box_calls() as calls:
        d.act(X)
    starts = calls[0][0].reshape(3, 2, 6, 4)  # shifted (a random plan: no cache), then one per gain set
    np.testing.assert_array_equal(starts[1], own)
    np.testing.assert_array_equal(starts[2], fast)


def test_guide_gains_are_checked_against_the_envs_gains():
    env, V = env_and_v("drone")
    d = esrl.make("deriver", "rspd", guide_start=True, guide_gains=[{"kp_xyz": 1.0}])
    with pytest.raises(ConfigError, match=r"unknown gains \['kp_xyz'\].*valid: \[.*'kp_xy'"):
        d.bind(env, V)
    with pytest.raises(ConfigError, match=r"guide_gains = \[\] is invalid"):
        esrl.make("deriver", "rspd", guide_start=True, guide_gains=[])


def test_searched_gains_scale_every_gain_within_the_range_and_follow_the_seed():
    table = {"a": 2.0, "b": 0.5, "c": 10.0}
    sets = rspd_mod.searched_gains(table, 64, [0.25, 4.0], seed=3)
    assert len(sets) == 64 and all(sorted(g) == ["a", "b", "c"] for g in sets)
    f = np.array([[g[k] / table[k] for k in "abc"] for g in sets])
    assert f.min() >= 0.25 and f.max() <= 4.0
    # log-uniform: about half of the factors below the geometric midpoint 1, in every gain
    assert np.all(np.abs((f < 1.0).mean(axis=0) - 0.5) < 0.15)
    assert rspd_mod.searched_gains(table, 64, [0.25, 4.0], seed=3) == sets
    assert rspd_mod.searched_gains(table, 64, [0.25, 4.0], seed=4) != sets


def test_searched_gains_leave_out_the_zero_gains():
    """A gain whose centre is 0 cannot be scaled: it is not a dimension of the search, so a table
    that gains a zero entry (the drone's glide) keeps exactly the sets it had."""
    table = {"a": 2.0, "b": 0.5, "c": 10.0}
    sets = rspd_mod.searched_gains({**table, "ab": 0.0}, 16, [0.25, 4.0], seed=3)
    assert sets == rspd_mod.searched_gains(table, 16, [0.25, 4.0], seed=3)
    assert rspd_mod.searched_names({**table, "ab": 0.0}) == ["a", "b", "c"]


def test_guide_search_base_centres_the_search_and_the_refinement_keeps_the_rest():
    env, _, d = drone_rspd(guide_start=True, guide_search=16, guide_keep=2, guide_refine=2, guide_refine_samples=4,
                           guide_search_base={"glide": 0.5, "kp_z": 6.0}, guide_gains=[{"full_thrust": 1.0}])
    searched = d.guide_candidates[1:]
    glide = np.array([g["glide"] for g in searched])
    kp_z = np.array([g["kp_z"] for g in searched])
    assert glide.min() >= 0.5 * 0.3 and glide.max() <= 0.5 * 8.0 and np.ptp(glide) > 0
    assert kp_z.min() >= 6.0 * 0.3 and kp_z.max() <= 6.0 * 8.0
    assert all("full_thrust" not in g for g in searched)  # 0 in the env's table: not searched
    # the refinement: its candidates keep each row's best value of the gains not searched
    X = states(env, "drone", 3, 21)
    seen = []
    orig = d._best_guides

    def spy(X_, L_, values, best):
        seen.append((np.array(values), None if best is None else np.array(best[2][0])))
        return orig(X_, L_, values, best)

    d._best_guides = spy
    d.guide_starts(X, np.full(3, 6))
    col = d._gain_names.index("full_thrust")
    assert len(seen) == 3  # the search, then 2 rounds
    for values, best in seen[1:]:
        np.testing.assert_array_equal(values[:, :, col], np.broadcast_to(best[:, col], values.shape[:2]))
        j = d._gain_names.index("glide")
        assert values[:, :, j].min() >= 0.5 * 0.3 - 1e-12 and values[:, :, j].max() <= 0.5 * 8.0 + 1e-12


def test_guide_search_keeps_each_rows_best_guide_plans_by_J():
    env, _, d = drone_rspd(guide_start=True, random_starts=0, guide_gains=[{}, FAST], guide_search=12, guide_keep=3)
    assert len(d.guide_candidates) == 2 + 12 and d.guide_candidates[:2] == [{}, FAST]
    X = states(env, "drone", 4, 14)
    # independently: every candidate's closed loop and its J by the gradient path of the objective
    plans = [d.guide_plan(X, g) for g in d.guide_candidates]
    J = np.stack([d.objective(X, P)[0] for P in plans])  # (candidates, rows)
    d.reset(X)
    with maximize_box_calls() as calls:
        d.act(X)
    starts = calls[0][0].reshape(1 + 3, 4, 6, 4)[1:]  # after the shifted (random) start: the kept guide plans
    for i in range(4):
        best = np.argsort(-J[:, i], kind="stable")[:3]
        for j in range(3):
            np.testing.assert_array_equal(starts[j, i], plans[best[j]][i])
        assert J[best[0], i] >= J[:2, i].max()  # the search never starts worse than the fixed gain sets
    assert len({tuple(np.argsort(-J[:, i])[:3]) for i in range(4)}) > 1  # rows keep different gain sets


def test_guide_search_is_deterministic():
    env, _, a = drone_rspd(guide_start=True, guide_search=8, guide_keep=2)
    _, _, b = drone_rspd(guide_start=True, guide_search=8, guide_keep=2)
    X = states(env, "drone", 3, 15)
    a.reset(X)
    b.reset(X)
    np.testing.assert_array_equal(a.act(X), b.act(X))


@pytest.mark.parametrize("kw, message", [
    (dict(guide_search=8), "guide_search = 8 needs guide_start = true"),
    (dict(guide_start=True, guide_search=-1), "guide_search = -1 is invalid"),
    (dict(guide_start=True, guide_search=8, guide_keep=0), "guide_keep = 0 is invalid"),
    (dict(guide_start=True, guide_search_range=[2.0, 1.0]), r"guide_search_range = \[2.0, 1.0\] is invalid"),
    (dict(guide_start=True, guide_search_range=[0.0, 1.0]), r"guide_search_range = \[0.0, 1.0\] is invalid"),
    (dict(guide_start=True, guide_search_range=[1.0]), r"guide_search_range = \[1.0\] is invalid"),
    (dict(guide_start=True, guide_search_base={"glide": 0.3}), "guide_search_base = .* needs guide_search > 0"),
    (dict(guide_start=True, guide_search=8, guide_search_base={"glide": -0.3}), r"guide_search_base.glide = -0.3 is invalid"),
])
def test_guide_search_config_errors(kw, message):
    with pytest.raises(ConfigError, match=message):
        esrl.make("deriver", "rspd", **kw)


def test_guide_refine_only_raises_each_rows_best_and_is_batch_independent():
    env, _, plain = drone_rspd(guide_start=True, guide_search=8, guide_keep=2)
    _, _, refined = drone_rspd(guide_start=True, guide_search=8, guide_keep=2, guide_refine=2, guide_refine_samples=6)
    X = states(env, "drone", 4, 16)
    L = np.full(4, 6)
    a, b = plain.guide_starts(X, L), refined.guide_starts(X, L)
    Ja = np.stack([plain.objective(X, P)[0] for P in a])
    Jb = np.stack([refined.objective(X, P)[0] for P in b])
    assert np.all(Jb[0] >= Ja[0]) and np.all(Jb[1] >= Ja[1])  # the kept plans are the best of a superset
    assert np.any(Jb[0] > Ja[0])  # and the refinement finds better gains somewhere
    assert np.all(Jb[0] >= Jb[1])  # best first
    for i in range(4):  # a row's starts do not depend on the other rows of the batch
        one = refined.guide_starts(X[i:i + 1], L[:1])
        for j in range(2):
            np.testing.assert_array_equal(one[j][0], b[j][i])


def test_guide_search_base_with_an_unknown_gain_fails_at_bind():
    env, V = env_and_v("drone")
    d = esrl.make("deriver", "rspd", guide_start=True, guide_search=8, guide_search_base={"glid": 0.3})
    with pytest.raises(ConfigError, match=r"guide_search_base has unknown gains \['glid'\].*valid: \[.*'glide'"):
        d.bind(env, V)


def test_guide_refine_needs_the_search():
    with pytest.raises(ConfigError, match="guide_refine = 2 needs guide_search > 0"):
        esrl.make("deriver", "rspd", guide_start=True, guide_refine=2)


def test_search_drone_preset_composes_into_a_valid_run():
    """experiment=table5_7_search: table5_7_guided with the guide search and its refinement."""
    from esrl.pipeline import prepare

    c = compose_experiment("table5_7_search")
    d = prepare(c).deriver
    cfg = d.config
    assert cfg.guide_start and len(cfg.guide_gains) == 3  # table5_7_guided's fixed sets are kept
    assert (cfg.guide_search, cfg.guide_keep, cfg.guide_refine, cfg.guide_refine_samples) == (1024, 3, 4, 64)
    assert cfg.guide_search_range == [0.3, 8.0] and cfg.first_plan == "rollout" and cfg.absorbing
    env, V = env_and_v("drone")
    d.bind(env, V)
    assert len(d.guide_candidates) == 3 + 1024
    assert c.tag == "table5_7_search"


def test_recovery_drone_preset_adds_the_ground_recovery_start():
    """experiment=table5_7_recovery: table5_7_search with a fourth fixed guide start that climbs
    (glide) with attitude loops fast enough to reach the moment bounds."""
    from esrl.pipeline import prepare

    c = compose_experiment("table5_7_recovery")
    cfg = prepare(c).deriver.config
    assert cfg.guide_gains[:3] == compose_experiment("table5_7_search").deriver.guide_gains
    rec = cfg.guide_gains[3]
    assert rec["glide"] == 0.2 and rec["k_rate"] == 200.0 and cfg.guide_search == 1024
    env, _ = env_and_v("drone")
    # independently of V: from 1 cm above the ground, tilted and sinking (evaluation state 46 of
    # Table 5.7), the env's own guide hits the ground within 5 steps; the recovery start does not
    x = np.array([[-0.957, 1.452, 0.011, 0.658, 0.927, -0.867, 0.28, 1.928, -0.794, 0.299, -0.224, -0.153]])
    for gains, crashes in (({}, True), (rec, False)):
        z = [x[0, 2]]
        xs = x.copy()
        for _ in range(20):
            xs = env.step(xs, env.guide_action(xs, gains=dict(gains)))
            z.append(xs[0, 2])
        assert (min(z) <= 0.0) == crashes, (gains, min(z))
    assert c.tag == "table5_7_recovery"
