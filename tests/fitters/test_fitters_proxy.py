"""proxy (3.8)-(3.10) and gproxy (3.27) against hand computations."""
import numpy as np
import pytest
from scipy.optimize import linprog

from esrl import registry
from esrl.fitters.base import FitData
from esrl.fitters.proxy import ProxyFitter


def make(name, **over):
    return registry.make("fitter", name, **over)


# ------------------------------------------------------------------ proxy

def proxy_problem():
    """4 states (the third is the goal), 3 actions, box [0, 2] x [0, 4], goal (0, 0).

    Scaled distances^2 to the goal: x0 (1, 0) -> 0.25, x1 (2, 4) -> 2, x3 (2, 0) -> 1, so
    w = [4, 0.5, w(goal) = weight of the nearest other sample = 4, 1].
    """
    X = np.array([[1.0, 0.0], [2.0, 4.0], [0.0, 0.0], [2.0, 0.0]])
    order = np.array([[0, 1, 2],   # action 0 truly best
                      [0, 0, 1],   # actions 0 and 1 tie for best
                      [1, 0, 1],
                      [2, 1, 0]])
    P = np.array([[1.0, 3.0, 2.0],    # P picks action 1: fn(0), fp(1)
                  [2.0, 0.2, 2.5],    # P picks action 2: fn(0), fn(1), fp(2)
                  [0.0, 5.0, 5.0],    # P ties actions 1 and 2: fp(2)
                  [0.0, 1.0, 2.0]])   # correct
    data = FitData({"current": X, "goal": np.zeros((1, 2)), "next_all": np.zeros((12, 2))},
                   {"order": order, "state_low": np.zeros(2), "state_high": np.array([2.0, 4.0])})
    return data, {"next_all": P.reshape(12, 1)}


def test_proxy_weights_goal_rule():
    data, _ = proxy_problem()
    f = make("proxy")
    f.bind(data)
    np.testing.assert_allclose(f.w, [4.0, 0.5, 4.0, 1.0])
    # weight_power 1: 1/||.|| = 1/sqrt(0.25), 1/sqrt(2), goal = max other, 1/sqrt(1)
    f = make("proxy", weight_power=1.0)
    f.bind(data)
    np.testing.assert_allclose(f.w, [2.0, 1 / np.sqrt(2.0), 2.0, 1.0])
    f = make("proxy", weight_power=0.0)  # uniform
    f.bind(data)
    np.testing.assert_allclose(f.w, [1.0, 1.0, 1.0, 1.0])
    with pytest.raises(Exception, match="weight_power"):
        make("proxy", weight_power=-1.0)


def test_proxy_fitness_by_hand_true_best():
    # ERRATA reading: u^k = the truly best action (the one P rates highest among ties).
    # row 0: fn(0) = 1 + 0.1 * 0 (u^k = u^0 itself), fp(1) = 1                 -> 2
    # row 1: u^k = action 0 (P = 2.0 > 0.2): fn(0) = 1, fn(1) = 1 + 0.1 min(1.8, 1) = 1.1, fp(2) = 1 -> 3.1
    # row 2: fp(2) = 1 -> 1; row 3: 0
    data, feats = proxy_problem()
    f = make("proxy")
    f.bind(data)
    r = f.fit(feats)
    assert r.fitness == pytest.approx(4 * 2 + 0.5 * 3.1 + 4 * 1 + 1 * 0)
    np.testing.assert_allclose(r.info["per_sample"], [2.0, 3.1, 1.0, 0.0])
    assert r.info["n_fn"] == 3 and r.info["n_fp"] == 3
    assert f.coverage(feats).tolist() == [False, False, False, True]


def test_proxy_fitness_by_hand_candidate_best():
    # u^k = argmax P: row 0: fn(0) = 1 + 0.1 min(|3 - 1|, 1) = 1.1; fp(1) = 1         -> 2.1
    # row 1: fn(0) = 1 + 0.1 * 0.5 = 1.05, fn(1) = 1 + 0.1 min(2.3, 1) = 1.1, fp(2) -> 3.15
    data, feats = proxy_problem()
    f = make("proxy", dist_reference="candidate_best")
    f.bind(data)
    r = f.fit(feats)
    np.testing.assert_allclose(r.info["per_sample"], [2.1, 3.15, 1.0, 0.0])
    assert r.fitness == pytest.approx(4 * 2.1 + 0.5 * 3.15 + 4 * 1)


def test_proxy_tie_tolerance_coverage_and_bad_values():
    data, feats = proxy_problem()
    P = feats["next_all"].reshape(4, 3).copy()
    P[2] = [0.0, 5.0, 5.0 - 1e-3]
    f = make("proxy", tie_tol=1e-2)  # 5 - 1e-3 ties with 5: still a false positive
    f.bind(data)
    assert f.fit({"next_all": P.reshape(12, 1)}).info["per_sample"][2] == 1.0
    f = make("proxy", tie_tol=1e-6)  # now action 1 alone is P's best: correct
    f.bind(data)
    r = f.fit({"next_all": P.reshape(12, 1)})
    assert r.info["per_sample"][2] == 0.0
    assert f.coverage({"next_all": P.reshape(12, 1)}).tolist() == [False, False, True, True]
    P[3, 0] = np.nan
    r = f.fit({"next_all": P.reshape(12, 1)})
    assert r.fitness == np.inf and not r.feasible and "non-finite" in r.reason
    assert f.coverage({"next_all": P.reshape(12, 1)}).tolist() == [False, False, True, False]


def test_order_classes_helper():
    rhs = np.array([[3.0, 1.0, 3.0, 2.0],
                    [1.0, 1.0 - 1e-12, 0.5, 0.5]])
    np.testing.assert_array_equal(ProxyFitter.order_classes(rhs), [[0, 2, 0, 1], [0, 0, 1, 1]])
    np.testing.assert_array_equal(ProxyFitter.order_classes(rhs, tie_tol=0.0), [[0, 2, 0, 1], [0, 1, 2, 2]])
    # leader rule: 1.0, 0.95, 0.9 with tol 0.06: 0.95 joins 1.0's class, 0.9 starts a new one
    np.testing.assert_array_equal(ProxyFitter.order_classes(np.array([[0.9, 1.0, 0.95]]), 0.06), [[1, 0, 0]])


# ------------------------------------------------------------------ gproxy

def gproxy_fit(values, best, **over):
    """values (N, M, q); next states are distinct points."""
    N, M, q = values.shape
    pts = np.arange(N * M, dtype=float)[:, None]
    f = make("gproxy", **over)
    f.bind(FitData({"next_all": pts}, {"best_action": np.asarray(best)}))
    return f, f.fit({"next_all": values.reshape(N * M, q)})


def test_gproxy_separable_gives_zero():
    values = np.array([[[0.0], [1.0], [2.0]],    # best action 2: d = [-2, -1]
                       [[5.0], [3.0], [4.0]]])   # best action 0: d = [-2, -1]
    f, r = gproxy_fit(values, [2, 0])
    assert r.feasible and r.fitness == 0.0 and r.info["separable"]
    assert r.coef[0] == 0.0 and r.coef[1] > 0  # beta_0 cancels; P must rate the best state highest
    D = np.array([-2.0, -1.0, -2.0, -1.0])
    assert np.all(D * r.coef[1] <= -0.001 + 1e-9)


def test_gproxy_infeasible_measure_by_hand():
    # d = -1 (state 0) and d = +1 (state 1): sum max(0, -b + 0.001) + max(0, b + 0.001) >= 0.002,
    # attained for every b in [-0.001, 0.001]
    values = np.array([[[0.0], [1.0]], [[0.0], [1.0]]])
    f, r = gproxy_fit(values, [1, 0])
    assert r.feasible and not r.info["separable"]
    assert r.fitness == pytest.approx(0.002, abs=1e-12)
    assert r.info["measure_primal"] == pytest.approx(0.002, abs=1e-9)
    # three rows d = -1, +1, +1 with epsilon = -0.01: min_b max(0, -b + .01) + 2 max(0, b + .01) = 0.02
    values = np.array([[[0.0], [1.0]], [[0.0], [1.0]], [[0.0], [1.0]]])
    f, r = gproxy_fit(values, [1, 0, 0], epsilon=-0.01)
    assert r.fitness == pytest.approx(0.02, abs=1e-12)


def test_gproxy_drops_identical_next_states():
    values = np.array([[[0.0], [1.0], [1.0]]])
    pts = np.array([[0.0], [1.0], [1.0]])  # actions 1 and 2 reach the same state
    f = make("gproxy")
    f.bind(FitData({"next_all": pts}, {"best_action": np.array([1])}))
    assert len(f.sub) == 1
    assert f.fit({"next_all": values.reshape(3, 1)}).fitness == 0.0
    f = make("gproxy", drop_identical=False)
    f.bind(FitData({"next_all": pts}, {"best_action": np.array([1])}))
    assert f.fit({"next_all": values.reshape(3, 1)}).fitness == pytest.approx(0.001)


def test_gproxy_warm_equals_linprog():
    rng = np.random.default_rng(0)
    N, M, q, eps = 30, 4, 3, -0.001
    F = rng.normal(size=(N * M, q))
    best = rng.integers(0, M, N)
    f = make("gproxy")
    f.bind(FitData({"next_all": rng.normal(size=(N * M, 2))}, {"best_action": best}))
    f.fit({"next_all": F})
    for step in range(4):
        F[:, step % q] = rng.normal(size=N * M)
        r = f.fit({"next_all": F}, changed=step % q)
        assert r.info["warm"]
        D = F[f.sub] - F[f.opt]
        R = len(D)
        # primal (3.27): variables [beta (q, free), s (R, <= 0)], D beta + s <= eps, min -sum s
        res = linprog(np.r_[np.zeros(q), -np.ones(R)], A_ub=np.c_[D, np.eye(R)], b_ub=np.full(R, eps),
                      bounds=[(None, None)] * q + [(None, 0)] * R, method="highs")
        assert r.fitness == pytest.approx(res.fun, rel=1e-7, abs=1e-10)
        assert r.info["measure_primal"] == pytest.approx(res.fun, rel=1e-6, abs=1e-9)


# ------------------------------------------------------------------ gproxy final-refit fallback

def _failing_solve(self):
    from esrl.fitters.lp import LPSolution, Status
    return LPSolution(Status.kInfeasible)  # what a numerically failed cold dual simplex reported


def test_gproxy_refit_falls_back_to_the_primal(monkeypatch):
    """A failed dual solve rejects the candidate during evolution, but a final refit (robust mode)
    re-solves (3.27) as a primal and keeps the model (magman seed 2/3 lost their evolved model)."""
    from esrl.fitters.lp import RowLP, robust_solves

    # hand example of test_gproxy_infeasible_measure_by_hand: d = -1, +1 -> measure 0.002
    values = np.array([[[0.0], [1.0]], [[0.0], [1.0]]])
    monkeypatch.setattr(RowLP, "solve", _failing_solve)
    f, r = gproxy_fit(values, [1, 0])
    assert r.fitness == np.inf and not r.feasible
    with robust_solves():
        r = f.fit({"next_all": values.reshape(4, 1)})
    assert r.feasible and r.info["fallback"] == "primal"
    assert r.fitness == pytest.approx(0.002, abs=1e-12)
    assert abs(r.coef[1]) <= 0.001 + 1e-12  # the optimal set is b in [-0.001, 0.001]
    # separable case (test_gproxy_separable_gives_zero): measure 0 and P rates the best state highest
    values = np.array([[[0.0], [1.0], [2.0]], [[5.0], [3.0], [4.0]]])
    f, _ = gproxy_fit(values, [2, 0])
    with robust_solves():
        r = f.fit({"next_all": values.reshape(6, 1)})
    assert r.fitness == 0.0 and r.coef[1] > 0
    assert np.all(np.array([-2.0, -1.0, -2.0, -1.0]) * r.coef[1] <= -0.001 + 1e-9)


def test_gproxy_fallback_drops_dependent_features(monkeypatch):
    """When the primal with every feature fails too, dependent columns (here feature 2 = 2 x
    feature 1, feature 3 = feature 1 - feature 2 / 4) are dropped by pivoted QR; the measure of the
    rest is that of the one-feature problem, 0.002."""
    from esrl.fitters import gproxy as gp
    from esrl.fitters.lp import RowLP, robust_solves

    values = np.array([[[0.0], [1.0]], [[0.0], [1.0]]])
    values = np.concatenate([values, 2 * values, 0.5 * values], axis=2)
    monkeypatch.setattr(RowLP, "solve", _failing_solve)
    calls = []
    real = gp.GProxyFitter.fallback

    def spy(self, Ds):
        import scipy.optimize
        orig = scipy.optimize.linprog

        def lp_once(c, **kw):  # the first (full) primal "fails", the reduced one runs
            calls.append(len(c) - kw["A_ub"].shape[0])
            if len(calls) == 1:
                class R:
                    status, x, message = 4, None, "numerical difficulties"
                return R()
            return orig(c, **kw)
        monkeypatch.setattr(scipy.optimize, "linprog", lp_once)
        try:
            return real(self, Ds)
        finally:
            monkeypatch.setattr(scipy.optimize, "linprog", orig)

    monkeypatch.setattr(gp.GProxyFitter, "fallback", spy)
    f, _ = gproxy_fit(values, [1, 0])
    with robust_solves():
        r = f.fit({"next_all": values.reshape(4, 3)})
    assert calls == [3, 1]
    assert r.info["fallback"] == "primal on 1 of 3 independent features"
    assert r.fitness == pytest.approx(0.002, abs=1e-12)
    assert np.count_nonzero(r.coef[1:]) <= 1


def test_gproxy_refit_reloads_the_lp():
    """A final refit (robust mode) must not solve on the LP state left by the evolution: here the
    live LP's only row is overwritten behind the fitter's back (as a stale or broken solver state
    would be); a warm fit with unchanged features would solve on it, the refit reloads the rows
    and returns the hand value 0.002 of test_gproxy_infeasible_measure_by_hand."""
    from esrl.fitters.lp import robust_solves

    values = np.array([[[0.0], [1.0]], [[0.0], [1.0]]])
    f, r = gproxy_fit(values, [1, 0])
    assert r.fitness == pytest.approx(0.002, abs=1e-12)
    lp, _ = f.models.get(1)
    lp.replace_row(0, np.array([1.0, 1.0]))  # d = (+1, +1): separable by b < 0, measure 0
    stale = f.fit({"next_all": values.reshape(4, 1)})
    assert stale.fitness == pytest.approx(0.0, abs=1e-12)  # the warm path trusts the live LP
    n_cold = f.n_cold
    with robust_solves():
        r = f.fit({"next_all": values.reshape(4, 1)})
    assert f.n_cold == n_cold + 1 and not r.info["warm"]
    assert r.fitness == pytest.approx(0.002, abs=1e-12)
