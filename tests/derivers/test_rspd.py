"""RSPD (thesis 5.3, Algorithm 7 as read in the ERRATA): objective (5.4)-(5.5), adjoint gradients,
plan cache, determinism, adaptive horizon."""
import numpy as np
import pytest

import esrl
from esrl import ConfigError
from esrl.derivers import rspd as rspd_mod
from esrl.derivers.box_penalty import BoxPenalty
from esrl.derivers.model_step import ModelStep
from esrl.derivers.qspd import BoxResult
from esrl.derivers.rspd import plan_value, plan_value_and_grad
from quadratic_v import QuadV, ValueOnlyV

PENDULUM_CH5 = dict(name="pseudo_huber", on="state", q=[100.0, 1.0], r=[0.1], cos_dims=[0])


_ENVS = {}


def env_and_v(name):
    if name not in _ENVS:
        if name == "pendulum":
            env = esrl.make("env", "pendulum", reward=PENDULUM_CH5)
            V = QuadV(np.diag([5.0, 0.1]), env.goal, wrap=[0])
        else:
            env = esrl.make("env", "drone")
            V = QuadV(np.diag([10.0, 10.0, 10.0] + [1.0] * 9), env.goal)
        _ENVS[name] = (env, V)
    return _ENVS[name]


def states(env, name, k, seed):
    X = env.sample_initial_states(k, seed)
    if name == "drone":
        X[:, 2] = 1.0
        X[:, 3:6] *= 0.3
    return X


def central_differences(value, P, lo, hi, rel):
    """dJ/dP (N, H, m) of value(P) -> (N,) by central differences with steps rel * (hi - lo)."""
    G = np.zeros_like(P)
    for k in range(P.shape[1]):
        for j in range(P.shape[2]):
            e = rel * (hi[j] - lo[j])
            Pp, Pm = P.copy(), P.copy()
            Pp[:, k, j] += e
            Pm[:, k, j] -= e
            G[:, k, j] = (value(Pp) - value(Pm)) / (2 * e)
    return G


@pytest.mark.parametrize("name", ["pendulum", "drone"])
@pytest.mark.parametrize("method,pw", [("euler", 0.0), ("rk4", 0.0), ("euler", 0.05), ("rk4", 0.3)])
def test_adjoint_gradient_vs_central_differences(name, method, pw):
    env, V = env_and_v(name)
    ms = ModelStep(env, method)
    H = 5
    X0 = states(env, name, 3, 1)
    rng = np.random.default_rng(0)
    m = env.n_actions
    lo, hi = env.action_low, env.action_high
    P = rng.uniform(lo + 0.1 * (hi - lo), hi - 0.1 * (hi - lo), size=(3, H, m))
    L = np.array([5, 3, 1])  # plans of different lengths in one batch
    J, G = plan_value_and_grad(ms, V, 0.97, X0, P, L, pw)
    np.testing.assert_allclose(J, plan_value(ms, V, 0.97, X0, P, L, pw), rtol=1e-13)
    Gfd = central_differences(lambda Q: plan_value(ms, V, 0.97, X0, Q, L, pw), P, lo, hi, 1e-5)
    assert np.all(G[1, 3:] == 0) and np.all(G[2, 1:] == 0)  # actions beyond a plan's length
    np.testing.assert_allclose(G, Gfd, rtol=1e-5, atol=1e-5 * np.abs(Gfd).max())


def test_objective_is_last_step_only():
    """J = rho(x_{H-1}, u_H, x_H) + gamma V(x_H) with x_k = f^s(x_{k-1}, u_k) (5.4)-(5.5)."""
    env, V = env_and_v("pendulum")
    ms = ModelStep(env, "euler")
    X0 = states(env, "pendulum", 2, 4)
    P = np.random.default_rng(1).uniform(-2, 2, size=(2, 4, 1))
    x = X0
    for k in range(3):
        x = ms.step(x, P[:, k])
    xH = ms.step(x, P[:, 3])
    ref = env.reward(x, P[:, 3], xH) + 0.9 * V.value(xH)
    np.testing.assert_allclose(plan_value(ms, V, 0.9, X0, P, np.array([4, 4])), ref, rtol=1e-13)


def test_path_weight_adds_the_earlier_rewards():
    """path_weight eps: J = eps sum_{k<L} rho(x_{k-1}, u_k, x_k) + rho(x_{L-1}, u_L, x_L) + gamma V(x_L),
    per row up to its own length L."""
    env, V = env_and_v("pendulum")
    ms = ModelStep(env, "rk4")
    X0 = states(env, "pendulum", 2, 5)
    P = np.random.default_rng(2).uniform(-2, 2, size=(2, 4, 1))
    L = np.array([4, 2])
    ref = np.empty(2)
    for b in range(2):
        x, acc = X0[b:b + 1], 0.0
        for k in range(L[b]):
            xn = ms.step(x, P[b:b + 1, k])
            r = env.reward(x, P[b:b + 1, k], xn)[0]
            acc += (0.25 * r) if k < L[b] - 1 else r + 0.9 * V.value(xn)[0]
            x = xn
        ref[b] = acc
    np.testing.assert_allclose(plan_value(ms, V, 0.9, X0, P, L, 0.25), ref, rtol=1e-13)
    assert not np.allclose(plan_value(ms, V, 0.9, X0, P, L), ref)  # the earlier rewards do count


def test_box_penalty_hand_values():
    """pen = mu sum_d (distance outside [low_d, high_d] / span_d)^2, zero inside, on the chosen dims."""
    pen = BoxPenalty([0.0, -1.5, -5.0], [2.0, 1.5, 5.0], dims=[0, 1], weight=4.0)
    X = np.array([[-0.1, 1.8, 9.0],    # below dim 0 by 0.1, above dim 1 by 0.3; dim 2 not penalised
                  [1.0, 0.0, 0.0],     # inside
                  [2.5, -1.5, 0.0]])   # above dim 0 by 0.5; dim 1 on the boundary
    v, g = pen.value_and_grad(X)
    np.testing.assert_allclose(v, [4.0 * ((0.1 / 2) ** 2 + (0.3 / 3) ** 2), 0.0, 4.0 * (0.5 / 2) ** 2], rtol=1e-14)
    np.testing.assert_allclose(pen.value(X), v, rtol=0)
    np.testing.assert_allclose(g, [[-2 * 4.0 * 0.1 / 4, 2 * 4.0 * 0.3 / 9, 0], [0, 0, 0], [2 * 4.0 * 0.5 / 4, 0, 0]],
                               rtol=1e-14)
    with pytest.raises(ConfigError, match="state_penalty_dims"):
        BoxPenalty([0.0], [1.0], dims=[1], weight=1.0)


def drone_out_of_box_states(env):
    """Drone states whose 5-step plans leave the box: near the ground falling, tilted near 1.5 rad."""
    X = states(env, "drone", 3, 2)
    X[0, 2], X[0, 8] = 0.02, 2.0          # 2 cm high, falling (w > 0 is down in the body frame)
    X[1, 3], X[1, 9] = 1.49, 1.3          # rolled 1.49 rad, rolling on
    X[2, 4], X[2, 10] = -1.499, -1.3
    return X


@pytest.mark.parametrize("method", ["euler", "rk4"])
def test_state_penalty_adjoint_vs_central_differences_and_hand_sum(method):
    env, V = env_and_v("drone")
    ms = ModelStep(env, method)
    pen = BoxPenalty(env.state_low, env.state_high, [2, 3, 4, 5], 1e3)
    X0 = drone_out_of_box_states(env)
    H, m = 5, env.n_actions
    lo, hi = env.action_low, env.action_high
    P = np.random.default_rng(3).uniform(lo + 0.1 * (hi - lo), hi - 0.1 * (hi - lo), size=(3, H, m))
    P[0, :, 0] = lo[0] + 0.2  # little thrust: the falling drone goes through the ground
    P[2, :, 2] = lo[2]  # full nose-down moment: the pitch runs on past -1.5 rad
    L = np.array([5, 4, 3])
    J0 = plan_value(ms, V, 0.97, X0, P, L, 0.05)
    J = plan_value(ms, V, 0.97, X0, P, L, 0.05, pen)
    ref = J0.copy()  # minus the penalty of every predicted state x_1..x_L, by hand
    for b in range(3):
        x = X0[b:b + 1]
        for k in range(L[b]):
            x = ms.step(x, P[b:b + 1, k])
            ref[b] -= pen.value(x)[0]
    assert np.all(J0 - ref > 1e-3)  # every row leaves the box: the test is not vacuous
    np.testing.assert_allclose(J, ref, rtol=1e-12)
    Jg, G = plan_value_and_grad(ms, V, 0.97, X0, P, L, 0.05, pen)
    np.testing.assert_allclose(Jg, J, rtol=1e-12)
    Gfd = central_differences(lambda Q: plan_value(ms, V, 0.97, X0, Q, L, 0.05, pen), P, lo, hi, 1e-6)
    np.testing.assert_allclose(G, Gfd, rtol=1e-5, atol=1e-5 * np.abs(Gfd).max())


@pytest.mark.parametrize("kw,match", [({"state_penalty": -1.0}, "state_penalty"),
                                      ({"state_penalty": float("inf")}, "state_penalty"),
                                      ({"state_penalty_dims": []}, "state_penalty_dims"),
                                      ({"state_penalty_dims": [-1]}, "state_penalty_dims")])
def test_state_penalty_is_validated(kw, match):
    with pytest.raises(ConfigError, match=match):
        esrl.make("deriver", "rspd", **kw)


def test_state_penalty_dims_outside_the_env_refused_at_bind():
    env, V = env_and_v("pendulum")
    d = esrl.make("deriver", "rspd", state_penalty=1.0, state_penalty_dims=[2])
    with pytest.raises(ConfigError, match=r"state_penalty_dims = \[2\].*0\.\.1"):
        d.bind(env, V)


@pytest.mark.parametrize("bad", [-0.1, 1.5, float("nan")])
def test_path_weight_is_validated(bad):
    with pytest.raises(ConfigError, match="path_weight"):
        esrl.make("deriver", "rspd", path_weight=bad)


@pytest.mark.parametrize("name", ["pendulum", "drone"])
def test_horizon_one_equals_qspd_objective(name):
    env, V = env_and_v(name)
    r = esrl.make("deriver", "rspd", horizon=1, gamma=0.95)
    q = esrl.make("deriver", "qspd", gamma=0.95)
    r.bind(env, V)
    q.bind(env, V)
    X = states(env, name, 5, 2)
    U = np.random.default_rng(2).uniform(env.action_low, env.action_high, size=(5, env.n_actions))
    Jr, Gr = r.objective(X, U[:, None, :])
    Jq, Gq = q.objective(X, U)
    np.testing.assert_allclose(Jr, Jq, rtol=1e-13)
    np.testing.assert_allclose(Gr[:, 0], Gq, rtol=1e-12, atol=1e-12 * np.abs(Gq).max())


def _scripted(monkeypatch, d, script):
    """Replace the optimiser: step i's best new plan is constant script[i][0] with value script[i][1];
    record the (state, remaining plan) pairs the cached plan is re-evaluated with."""
    H, m = d.config.horizon, d.env.n_actions
    calls = {"step": 0, "reeval": []}

    def fake_maximize(fg, U0, lo, hi, **kw):
        a, v = script[calls["step"]]
        calls["step"] += 1
        N = U0.shape[0]
        u = np.tile(np.asarray(U0), 1)
        u[:] = a
        f = np.full(N, v - 1.0)
        f[0] = v  # the first start wins
        return BoxResult(u=u, f=f, iterations=np.zeros(N, int), warm=np.full(N, np.nan), n_calls=1, n_rows=N)

    def fake_value(ms, model, gamma, X, P, L, path_weight=0.0, penalty=None, frozen=None):
        calls["reeval"].append((X.copy(), [P[i, :L[i]].copy() for i in range(len(L))]))
        return np.array([sum(p[:, 0]) for p in calls["reeval"][-1][1]], dtype=float)  # V_cache := sum of actions

    monkeypatch.setattr(rspd_mod, "maximize_box", fake_maximize)
    monkeypatch.setattr(rspd_mod, "plan_value", fake_value)
    return calls


def test_plan_cache_rule_scripted(monkeypatch):
    env, V = env_and_v("pendulum")
    d = esrl.make("deriver", "rspd", horizon=3, gamma=0.9)
    d.bind(env, V)
    # V_cache of the remaining cached plan [a, a, ...] is its sum of actions (fake_value)
    script = [(1.0, -5.0),   # step 0: no cache -> new plan [1, 1, 1], apply its first action
              (1.5, 1.0),    # step 1: V_cache = 1 + 1 = 2 > 1 -> keep, apply cache[1] = 1
              (0.5, 0.9),    # step 2: V_cache = 1 > 0.9 -> keep, apply cache[2] = 1
              (-0.5, -9.0),  # step 3: cache used up -> replace even though -9 < anything
              (0.25, -1.0),  # step 4: V_cache = -0.5 - 0.5 = -1.0 <= -1.0 -> replace (>=)
              ]
    calls = _scripted(monkeypatch, d, script)
    x0 = np.array([[0.3, 0.0]])
    d.reset(x0)
    applied, replaced = [], []
    X = x0
    for i in range(len(script)):
        applied.append(float(d.act(X)[0, 0]))
        replaced.append(bool(d.last_info["replaced"][0]))
        X = X + 0.01 * (i + 1)  # any new state
    assert applied == [1.0, 1.0, 1.0, -0.5, 0.25]
    assert replaced == [True, False, False, True, True]
    # re-evaluations: from the current state, with the remaining part of the cached plan
    states_seen = [r[0][0] for r in calls["reeval"]]
    plans_seen = [r[1][0][:, 0].tolist() for r in calls["reeval"]]
    assert plans_seen == [[1.0, 1.0], [1.0], [-0.5, -0.5]]  # step 3 (used up) needs no re-evaluation
    np.testing.assert_allclose(states_seen[0], x0[0] + 0.01)
    np.testing.assert_allclose(states_seen[2], x0[0] + 0.01 + 0.02 + 0.03 + 0.04)


def test_shifted_cache_is_a_start():
    env, V = env_and_v("pendulum")
    d = esrl.make("deriver", "rspd", horizon=4, gamma=0.9, iterations=5)
    d.bind(env, V)
    seen = []
    orig = rspd_mod.maximize_box

    def spy(fg, U0, lo, hi, **kw):
        seen.append(np.array(U0))
        return orig(fg, U0, lo, hi, **kw)

    X = states(env, "pendulum", 2, 3)
    d.reset(X)
    d.act(X)
    cache = d.cache.copy()
    rspd_mod.maximize_box = spy
    try:
        d.act(env.step(X, cache[:, 0]))
    finally:
        rspd_mod.maximize_box = orig
    starts = seen[0].reshape(2, 2, 4, 1)  # (start, row, H, m): random, then shifted cache
    np.testing.assert_array_equal(starts[1, :, :3], cache[:, 1:])
    np.testing.assert_array_equal(starts[1, :, 3], cache[:, 3])  # padded with the last action
    assert np.all(np.abs(starts[0]) <= 2.0)


def test_determinism_and_seed():
    env, V = env_and_v("pendulum")
    X0 = states(env, "pendulum", 3, 7)

    def run(seed, X0=X0, steps=4):
        d = esrl.make("deriver", "rspd", horizon=5, gamma=0.95, seed=seed, iterations=10)
        d.bind(env, V)
        d.reset(X0)
        X, out = X0, []
        for _ in range(steps):
            U = d.act(X)
            out.append(U)
            X = env.step(X, U)
        return np.array(out), d

    a, da = run(3)
    b, _ = run(3)
    np.testing.assert_array_equal(a, b)
    # the random plans of an episode depend on (seed, its initial state) only
    d1 = esrl.make("deriver", "rspd", seed=3)
    d1.bind(env, V)
    d1.reset(X0)
    d2 = esrl.make("deriver", "rspd", seed=3)
    d2.bind(env, V)
    d2.reset(X0[1:2])
    np.testing.assert_array_equal(d1._random_plans()[1], d2._random_plans()[0])
    d3 = esrl.make("deriver", "rspd", seed=4)
    d3.bind(env, V)
    d3.reset(X0)
    assert not np.array_equal(d1._random_plans(), d3._random_plans())


def test_optimised_plan_not_worse_than_starts():
    env, V = env_and_v("drone")
    d = esrl.make("deriver", "rspd", horizon=6, gamma=0.99, iterations=15)
    d.bind(env, V)
    X = states(env, "drone", 4, 0)
    d.reset(X)
    U = d.act(X)
    assert U.shape == (4, 4)
    assert np.all(U >= env.action_low) and np.all(U <= env.action_high)
    J = plan_value(d.ms, V, 0.99, X, d.cache, np.full(4, 6), d.config.path_weight)
    np.testing.assert_allclose(J, d.last_info["v_cand"], rtol=1e-12)
    assert d.last_info["replaced"].all()
    np.testing.assert_array_equal(U, d.cache[:, 0])


def test_adaptive_horizon_rule():
    env, V = env_and_v("pendulum")
    d = esrl.make("deriver", "rspd", horizon=4, min_horizon=2, adaptive_horizon=True, gamma=0.9, iterations=3)
    d.bind(env, V)
    far, mid, near = np.array([[2.0, 0.0]]), np.array([[1.0, 0.0]]), np.array([[0.2, 0.0]])
    d.reset(far)
    d.act(far)
    assert d.last_info["horizons"].tolist() == [4]
    d.act(mid)  # V rose: shorten
    assert d.last_info["horizons"].tolist() == [3]
    d.act(near)
    assert d.last_info["horizons"].tolist() == [2]
    d.act(near)  # equal counts as not dropping; min_horizon bounds it
    assert d.last_info["horizons"].tolist() == [2]
    d.act(far)  # V dropped: back to H
    assert d.last_info["horizons"].tolist() == [4]
    # V rose again: horizon 3, and a new plan made now has that length
    d.act(near)
    if d.last_info["replaced"][0]:
        assert d.cache_len[0] == 3


def test_requires_grad_and_config_errors():
    env, _ = env_and_v("pendulum")
    d = esrl.make("deriver", "rspd")
    assert d.requires == {"value", "grad"}
    with pytest.raises(ConfigError, match=r"deriver=rspd needs a V model with grad; ValueOnlyV offers only value"):
        d.bind(env, ValueOnlyV())
    with pytest.raises(ConfigError, match="horizon = 0 is invalid"):
        esrl.make("deriver", "rspd", horizon=0)
    with pytest.raises(ConfigError, match="min_horizon = 5 is invalid"):
        esrl.make("deriver", "rspd", horizon=3, min_horizon=5)
    with pytest.raises(ConfigError, match="model = 'exact' is invalid"):
        esrl.make("deriver", "rspd", model="exact")


def test_long_horizon_reaches_a_goal_one_step_cannot_see():
    """Double integrator p'' = u, V = -p^2: one Euler step does not move p, so QSPD (H = 1) sees no
    effect of u on V; RSPD with H = 15 plans through the velocity and reaches the goal."""
    from dataclasses import dataclass, field

    import sympy

    from esrl.envs.base import Env, EnvConfig
    from esrl.envs.rewards import RewardConfig
    from esrl.evaluation import simulate

    @dataclass
    class DIConfig(EnvConfig):
        dt: float = 0.1
        reward: RewardConfig = field(default_factory=lambda: RewardConfig(name="quadratic", on="state",
                                                                          q=[1.0, 0.0], r=[0.01]))

    class DoubleIntegrator(Env):
        Config = DIConfig
        state_names = ("p", "v")
        action_names = ("u",)
        default_state_low, default_state_high = (-5.0, -5.0), (5.0, 5.0)
        default_action_low, default_action_high = (-1.0,), (1.0,)
        default_goal = (0.0, 0.0)

        def dynamics(self, x, u):
            return np.stack([x[:, 1], u[:, 0]], axis=1)

        def symbolic_dynamics(self, x, u):
            return sympy.Matrix([x[1], u[0]])

    env = DoubleIntegrator(DIConfig())
    V = QuadV(np.diag([1.0, 0.0]), [0.0, 0.0])
    x0 = np.array([[3.0, 0.0], [-2.0, 1.0]])
    q = esrl.make("deriver", "qspd", gamma=0.95)
    q.bind(env, V)
    r = esrl.make("deriver", "rspd", horizon=15, gamma=0.95, iterations=20)
    r.bind(env, V)
    res_q = simulate(env, q, x0, 60)
    res_r = simulate(env, r, x0, 60)
    assert np.all(np.abs(res_r.states[:, -1, 0]) < 0.3)
    assert np.all(np.abs(res_q.states[:, -1, 0]) > 2.5)
    assert np.all(res_r.returns > res_q.returns)
