"""modea / modeab / modeabc against independent computations (lstsq, SLSQP, linprog, hand-derived LP)."""
import numpy as np
import pytest
from scipy import sparse
from scipy.optimize import linprog, minimize

from esrl import registry
from esrl.fitters.base import FitData


def make(name, **over):
    return registry.make("fitter", name, **over)


def random_problem(seed, N=40, q=4, K=20, gamma=0.9, goal_sample=False):
    """States in [-1,1]^2, goal 0; features tanh ridges plus -||x||^2 (condition B feasible)."""
    rng = np.random.default_rng(seed)
    X = rng.uniform(-1, 1, (N, 2))
    if goal_sample:
        X[0] = 0.0
    pts = {"current": X, "next": 0.8 * X + 0.05 * rng.normal(size=X.shape), "goal": np.zeros((1, 2)),
           "support": rng.uniform(-1, 1, (K, 2))}
    r = -np.sum(X ** 2, axis=1) - 0.05 * rng.uniform(size=N)
    if goal_sample:
        r[0] = 0.0
    params = [None] + [(rng.normal(size=2), rng.normal()) for _ in range(q - 1)]

    def col(p, P):
        return -np.sum(P ** 2, axis=1) if p is None else np.tanh(P @ p[0] + p[1])

    def feats(names):
        return {n: np.stack([col(p, pts[n]) for p in params], axis=1) for n in names}

    return FitData(pts, {"reward": r}, gamma=gamma), feats, params, col, rng


def weighted(data, feats, zero_reward=None):
    r = data.arrays["reward"]
    a = np.abs(r)
    a = np.where(a == 0, a[a > 0].min() if zero_reward is None else zero_reward, a)
    L = 1 / a
    F = feats(["current", "next"])
    N = len(r)
    O = np.c_[np.ones(N), F["current"]] - data.gamma * np.c_[np.ones(N), F["next"]]
    return L[:, None] * O, L * r


# ------------------------------------------------------------------ modea

@pytest.mark.parametrize("zero_reward", [None, 0.5])
def test_modea_is_weighted_least_squares(zero_reward):
    data, feats, *_ = random_problem(0, goal_sample=True)
    f = make("modea", zero_reward=zero_reward)
    f.bind(data)
    r = f.fit(feats(f.needs))
    A, t = weighted(data, feats, zero_reward)
    ref = np.linalg.lstsq(A, t, rcond=None)[0]
    np.testing.assert_allclose(r.coef, ref, rtol=1e-9, atol=1e-10)
    assert r.fitness == pytest.approx(np.mean((A @ ref - t) ** 2), rel=1e-10)
    assert r.info["zero_reward"] == (zero_reward or np.abs(data.arrays["reward"][1:]).min())
    np.testing.assert_allclose(t[1:], -1.0)  # Condition A: every non-goal target is -1
    assert t[0] == 0.0


# ------------------------------------------------------------------ modeab

def slsqp(A, t, Td, G, omega, coef_bound=None):
    q1 = A.shape[1]
    x0 = np.linalg.lstsq(A, t, rcond=None)[0]
    bounds = None if coef_bound is None else [(None, None)] + [(-coef_bound, coef_bound)] * (q1 - 1)
    if bounds is not None:
        x0 = np.r_[x0[0], np.clip(x0[1:], -coef_bound, coef_bound)]
    cons = [] if Td is None else [dict(type="eq", fun=lambda b: np.array([Td @ b]), jac=lambda b: Td[None]),
                                  dict(type="ineq", fun=lambda b: omega - G @ b, jac=lambda b: -G)]
    res = minimize(lambda b: 0.5 * np.sum((A @ b - t) ** 2), x0, jac=lambda b: A.T @ (A @ b - t),
                   constraints=cons, bounds=bounds, method="SLSQP", options=dict(maxiter=500, ftol=1e-14))
    assert res.success, res.message
    return res.x


@pytest.mark.parametrize("qp_solver", ["ldp", "highs"])
@pytest.mark.parametrize("omega", [-0.001, -0.5, -2.0])
def test_modeab_constraints_and_slsqp(omega, qp_solver):
    data, feats, *_ = random_problem(1, N=30, q=3, K=15)
    f = make("modeab", omega=omega, support="support", qp_solver=qp_solver)
    assert set(f.needs) == {"current", "next", "goal", "support"}
    f.bind(data)
    F = feats(f.needs)
    r = f.fit(F)
    assert r.feasible, r.reason
    beta = r.coef
    Td = np.r_[1.0, F["goal"][0]]
    G = np.c_[np.zeros(15), F["support"] - F["goal"]]
    assert abs(Td @ beta) < 1e-8
    assert np.max(G @ beta) <= omega + 1e-6
    A, t = weighted(data, feats)
    ref = slsqp(A, t, Td, G, omega)
    obj, obj_ref = np.mean((A @ beta - t) ** 2), np.mean((A @ ref - t) ** 2)
    assert r.fitness == pytest.approx(obj, rel=1e-12)
    assert obj <= obj_ref * (1 + 1e-6) + 1e-12
    assert obj == pytest.approx(obj_ref, rel=1e-5)
    np.testing.assert_allclose(beta, ref, rtol=1e-3, atol=1e-4)
    if omega <= -0.5:
        assert r.info["active"] > 0 and r.info["qp_solver"] == qp_solver  # the QP path was used


@pytest.mark.parametrize("qp_solver", ["ldp", "highs"])
def test_coef_bound_for_mse_modea_modeab_against_scipy(qp_solver):
    """App. B.2 |beta_j| <= b (j >= 1): mse/modea = bounded least squares (checked against a
    projected-gradient-free reference, SLSQP with bounds), modeab = the bounded QP."""
    data, feats, *_ = random_problem(4, N=40, q=4, K=20)
    F = {n: 2.0 * v for n, v in feats(["current", "next", "goal", "support"]).items()}
    A, t = weighted(data, lambda names: {n: F[n] for n in names})
    free = make("modea")
    free.bind(data)
    unb = free.fit(F)
    b = 0.5 * float(np.max(np.abs(unb.coef[1:])))  # binds
    for name in ("modea", "modeab"):
        kw = dict(coef_bound=b) if name == "modea" else dict(coef_bound=b, omega=-0.1, support="support",
                                                              qp_solver=qp_solver)
        f = make(name, **kw)
        f.bind(data)
        r = f.fit(F)
        assert r.feasible, r.reason
        assert np.max(np.abs(r.coef[1:])) <= b * (1 + 1e-9)
        if name == "modea":
            Td, G, om = None, None, None  # no condition B
        else:
            Td, G, om = np.r_[1.0, F["goal"][0]], np.c_[np.zeros(20), F["support"] - F["goal"]], -0.1
        ref = slsqp(A, t, Td, G, om, coef_bound=b)
        obj, obj_ref = np.mean((A @ r.coef - t) ** 2), np.mean((A @ ref - t) ** 2)
        assert r.fitness == pytest.approx(obj, rel=1e-12)
        assert obj == pytest.approx(obj_ref, rel=1e-5)
        assert obj > unb.fitness  # the bound costs something
    # mse: the plain Bellman least squares, bounded
    m = make("mse", target="bellman", coef_bound=b)
    m.bind(data)
    rm = m.fit(F)
    N = len(data.arrays["reward"])
    O = np.c_[np.ones(N), F["current"]] - data.gamma * np.c_[np.ones(N), F["next"]]
    ref = slsqp(O, data.arrays["reward"], None, None, None, coef_bound=b)
    assert np.max(np.abs(rm.coef[1:])) <= b * (1 + 1e-9)
    assert rm.fitness == pytest.approx(np.mean((O @ ref - data.arrays["reward"]) ** 2), rel=1e-5)
    with pytest.raises(Exception, match="coef_bound"):
        make("mse", coef_bound=1.0, max_features=3)


@pytest.mark.parametrize("qp_solver", ["ldp", "highs"])
def test_modeab_support_current_drops_goal_sample_and_handles_rank_deficiency(qp_solver):
    data, feats, *_ = random_problem(2, N=30, q=3, goal_sample=True)

    def dup(names):
        F = feats(names)
        return {k: np.c_[v, v[:, 1]] for k, v in F.items()}

    f = make("modeab", omega=-0.2, qp_solver=qp_solver)
    f.bind(data)
    assert 0 not in f.support_rows and len(f.support_rows) == 29
    r = f.fit(dup(f.needs))
    assert r.feasible, r.reason
    F = dup(["current", "goal"])
    G = np.c_[np.zeros(29), F["current"][1:] - F["goal"]]
    assert abs(np.r_[1.0, F["goal"][0]] @ r.coef) < 1e-8
    assert np.max(G @ r.coef) <= -0.2 + 1e-6
    assert r.info["active"] > 0 and r.info["rank"] == 3
    Fd = dup(["current", "next"])
    L = 1 / np.where(data.arrays["reward"] == 0, r.info["zero_reward"], np.abs(data.arrays["reward"]))
    A = L[:, None] * (np.c_[np.ones(30), Fd["current"]] - 0.9 * np.c_[np.ones(30), Fd["next"]])
    t = L * data.arrays["reward"]
    ref = slsqp(A, t, np.r_[1.0, F["goal"][0]], G, -0.2)
    assert r.fitness == pytest.approx(np.mean((A @ ref - t) ** 2), rel=1e-5)


# ------------------------------------------------------------------ modeabc

def linprog_417(f, F, coef_bound=None):
    """Cold scipy linprog of the primal (4.17) for a bound modeabc fitter (|beta_j| <= coef_bound
    for j >= 1 when given; a number or one bound per feature)."""
    cfg = f.config
    Fc, Fn, Fg = F["current"], F["next"], F["goal"]
    Fs = (F["current"] if cfg.support == "current" else F["support"])[f.support_rows]
    N = len(Fc)
    Oh = f.L[:, None] * (np.c_[np.ones(N), Fc] - f.gamma * np.c_[np.ones(N), Fn])
    T = f.T_hat
    q1, k = Oh.shape[1], len(Fs)
    I = sparse.eye(N)
    A_eq = sparse.vstack([sparse.hstack([sparse.csr_matrix(Oh), I, I, I]),
                          sparse.hstack([sparse.csr_matrix(np.r_[1.0, Fg[0]][None]), sparse.csr_matrix((1, 3 * N))])])
    A_ub = sparse.hstack([sparse.csr_matrix(np.c_[np.zeros(k), Fs - Fg]), sparse.csr_matrix((k, 3 * N))])
    c = np.r_[np.zeros(q1), -cfg.w3 * np.ones(N), -cfg.w2 * np.ones(N), cfg.w1 * np.ones(N)]
    cb = np.broadcast_to(np.inf if coef_bound is None else np.asarray(coef_bound, dtype=float), (q1 - 1,))
    bounds = [(None, None)] + [(-v, v) if np.isfinite(v) else (None, None) for v in cb] + [(None, 0)] * N + [(min(t, 0.0), 0) for t in T] + [(0, None)] * N
    return linprog(c, A_ub=A_ub, b_ub=np.full(k, cfg.omega), A_eq=A_eq, b_eq=np.r_[T, 0.0], bounds=bounds,
                   method="highs")


def test_modeabc_hand_derived_lp():
    """1 feature p(x) = x, 3 samples, gamma = 0, goal 0, one support point x = 2.

    V = beta_0 + b x, T_des beta = beta_0 = 0; condition B: 2 b <= omega = -0.001, so b <= -0.0005.
    L O = [1/|r_i|, x_i/|r_i|] with c = x/|r| = [2500, 1, -1] and errors e_i = -1 - c_i b.
    For b <= -0.0005 the cost is w1 e_1 - w2 e_2 + (-w3 e_3 - (w3 - w2)), slope -2500 + 10 - 100 < 0 in b:
    the optimum is b = -0.0005 with e = [0.25, -0.9995, -1.0005] (one error in each region) and
    objective 0.25 + 9.995 + (100.05 - 90) = 20.295.
    """
    x = np.array([[2.5], [1.0], [-1.0]])
    data = FitData({"current": x, "next": np.zeros((3, 1)), "goal": np.zeros((1, 1)), "support": np.array([[2.0]])},
                   {"reward": np.array([-0.001, -1.0, -1.0])}, gamma=0.0)
    for normalize in (True, False):
        f = make("modeabc", support="support", normalize=normalize)
        f.bind(data)
        r = f.fit({"current": x, "next": np.zeros((3, 1)), "goal": np.zeros((1, 1)), "support": np.array([[2.0]])})
        assert r.feasible, r.reason
        np.testing.assert_allclose(r.coef, [0.0, -0.0005], atol=1e-10)
        assert r.info["objective"] == pytest.approx(20.295, rel=1e-9)
        assert r.fitness == pytest.approx(20.295 / 3 if normalize else 20.295, rel=1e-9)
        assert r.info["region"].tolist() == [0, 1, 2]
        assert r.info["n_region"] == [1, 1, 1]
    res = linprog_417(f, {"current": x, "next": np.zeros((3, 1)), "goal": np.zeros((1, 1)),
                          "support": np.array([[2.0]])})
    assert res.fun == pytest.approx(20.295, rel=1e-9)


@pytest.mark.parametrize("support", ["current", "support"])
def test_modeabc_warm_resolve_equals_cold_linprog(support):
    data, feats, params, col, rng = random_problem(3, N=60, q=6, K=30, goal_sample=(support == "current"))
    f = make("modeabc", support=support)
    f.bind(data)
    F = feats(f.needs)
    r = f.fit(F)
    assert r.feasible and not r.info["warm"]
    for step in range(6):
        j = int(rng.integers(1, 6))
        params[j] = (rng.normal(size=2), rng.normal())
        for n in F:
            F[n][:, j] = col(params[j], data.point_sets[n])
        changed = j if step % 2 == 0 else None  # the hint is optional: the column diff decides
        r = f.fit(F, changed=changed)
        res = linprog_417(f, F)
        assert res.status == 0
        assert r.feasible and r.info["warm"]
        assert r.fitness == pytest.approx(res.fun / 60, rel=1e-7, abs=1e-10)
        assert r.info["objective"] == pytest.approx(r.info["lp_objective"], rel=1e-7, abs=1e-9)
        assert abs(np.r_[1.0, F["goal"][0]] @ r.coef) < 1e-7
        assert r.info["condition_b_violation"] <= 1e-6
    assert f.n_warm == 6 and f.n_cold == 1
    # two columns at once, and a fresh (cold) fitter agree
    for j in (1, 2):
        params[j] = (rng.normal(size=2), rng.normal())
        for n in F:
            F[n][:, j] = col(params[j], data.point_sets[n])
    r = f.fit(F)
    g = make("modeabc", support=support, warm_start=False)
    g.bind(data)
    rc = g.fit(F)
    assert r.info["warm"] and not rc.info["warm"]
    assert r.fitness == pytest.approx(rc.fitness, rel=1e-7)


def test_modeabc_reject_goes_back_to_the_accepted_fit():
    """Hill climbing: fit A (kept), fit B (rejected, reject()), fit C = A with another column
    changed. C must equal a cold fit of C (the rejected B rows are put back) and warm-start."""
    data, feats, params, col, rng = random_problem(5, N=60, q=6, K=30)
    f = make("modeabc", support="support")
    f.bind(data)
    F = feats(f.needs)
    f.fit(F)  # A
    for trial in range(5):
        FB = {n: v.copy() for n, v in F.items()}
        for j in (1, 3):  # B: two columns, then rejected
            p = (rng.normal(size=2), rng.normal())
            for n in FB:
                FB[n][:, j] = col(p, data.point_sets[n])
        rb = f.fit(FB)
        f.reject()
        j = 2 if trial % 2 else 4  # C: one other column of A
        p = (rng.normal(size=2), rng.normal())
        for n in F:
            F[n][:, j] = col(p, data.point_sets[n])
        rc = f.fit(F)
        g = make("modeabc", support="support", warm_start=False)
        g.bind(data)
        cold = g.fit(F)
        assert rc.info["warm"]
        assert rc.fitness == pytest.approx(cold.fitness, rel=1e-7, abs=1e-12)
        assert rc.fitness == pytest.approx(linprog_417(f, F).fun / 60, rel=1e-7, abs=1e-10)
        assert rb.fitness != pytest.approx(rc.fitness, rel=1e-9)  # B really was another LP
    # reject() after an early failure (bad values) changes nothing
    Fbad = {n: v.copy() for n, v in F.items()}
    Fbad["current"][0, 1] = np.nan
    assert not np.isfinite(f.fit(Fbad).fitness)
    f.reject()
    again = f.fit(F)
    assert again.fitness == pytest.approx(rc.fitness, rel=1e-9)


@pytest.mark.parametrize("bound", [0.05, 0.3])
def test_modeabc_coef_bound_matches_bounded_linprog_cold_and_warm(bound):
    """App. B.2: |beta_j| <= b (j >= 1) inside the LP; the bias stays free. Checked against
    scipy's linprog of the bounded primal, cold and after warm one-column changes."""
    data, feats, params, col, rng = random_problem(7, N=60, q=6, K=30)
    # scale the features very differently: the bound is on the raw beta, the LP scales columns
    mult = np.array([1.0, 30.0, 0.01, 5.0, 1.0, 0.2])
    F = {n: v * mult for n, v in feats(["current", "next", "goal", "support"]).items()}
    f = make("modeabc", support="support", coef_bound=bound)
    f.bind(data)
    free = make("modeabc", support="support")
    free.bind(data)
    for step in range(5):
        r = f.fit(F)
        ref = linprog_417(f, F, coef_bound=bound)
        assert ref.status == 0
        assert r.feasible and r.info["warm"] == (step > 0)
        assert r.fitness == pytest.approx(ref.fun / 60, rel=1e-7, abs=1e-10)
        assert np.max(np.abs(r.coef[1:])) <= bound * (1 + 1e-9)
        unb = free.fit(F)
        if np.max(np.abs(unb.coef[1:])) > bound:  # the bound binds: the optimum got worse
            assert r.fitness > unb.fitness + 1e-9
        j = int(rng.integers(1, 6))
        params[j] = (rng.normal(size=2), rng.normal())
        for n in F:
            F[n][:, j] = mult[j] * col(params[j], data.point_sets[n])
    assert f.n_warm == 4 and f.n_cold == 1


def test_coef_bounds_hand_derived_and_mse():
    """coef_norm: |beta_j| <= bound / n_j. Feature p = 10 x on x = 1, 2, 3 (values 10, 20, 30):
    n = 30 (max_abs) or 20 (range). Target y = 5 p (beta_1 = 5 unbounded), coef_bound 1: the
    bound binds, beta_1 = 1/n and the bias is the mean residual mean((5 - 1/n) p) = 20 (5 - 1/n):
    max_abs 20 * 149/30 = 99.333..., range 20 * 4.95 = 99; unnormalised beta_1 = 1, bias 80."""
    from esrl.fitters.mse import coef_bounds
    Fc = np.array([[10.0, 0.0, -4.0], [20.0, 0.0, 2.0], [30.0, 0.0, 1.0]])
    np.testing.assert_allclose(coef_bounds(2.0, "max_abs", Fc), [2 / 30, 2.0, 2 / 4])
    np.testing.assert_allclose(coef_bounds(2.0, "range", Fc), [2 / 20, 2.0, 2 / 6])
    assert coef_bounds(2.0, None, Fc) == 2.0 and coef_bounds(None, None, Fc) is None
    x = np.array([[1.0], [2.0], [3.0]])
    data = FitData({"current": x}, {"target": 50.0 * x[:, 0]}, gamma=0.9)
    for norm, beta in ((None, [80.0, 1.0]), ("max_abs", [20 * 149 / 30, 1 / 30]), ("range", [99.0, 0.05])):
        m = make("mse", coef_bound=1.0, coef_norm=norm)
        m.bind(data)
        r = m.fit({"current": 10.0 * x})
        np.testing.assert_allclose(r.coef, beta, rtol=1e-9)
    for bad, match in ((dict(coef_bound=1.0, coef_norm="max"), "coef_norm = 'max' is invalid"),
                       (dict(coef_norm="range"), "needs a coef_bound")):
        for name in ("mse", "modea", "modeab", "modeabc"):
            with pytest.raises(Exception, match=match):
                make(name, **bad)


@pytest.mark.parametrize("norm", ["max_abs", "range"])
def test_modea_modeab_coef_norm_equal_bound_fit_of_normalised_features(norm):
    """A bound on the weights of p_j / n_j: fitting the normalised features with the plain bound
    and dividing their weights by n_j must give the same model."""
    data, feats, *_ = random_problem(5, N=40, q=4, K=20)
    mult = np.array([1.0, 40.0, 0.02, 3.0])
    F = {n: v * mult for n, v in feats(["current", "next", "goal", "support"]).items()}
    Fc = F["current"]
    nj = np.abs(Fc).max(axis=0) if norm == "max_abs" else Fc.max(axis=0) - Fc.min(axis=0)
    for name, kw in (("modea", {}), ("modeab", dict(omega=-0.01, support="support"))):
        f = make(name, coef_bound=2.0, coef_norm=norm, **kw)
        f.bind(data)
        r = f.fit(F)
        g = make(name, coef_bound=2.0, **kw)
        g.bind(data)
        rn = g.fit({n: v / nj for n, v in F.items()})
        assert r.feasible and rn.feasible
        assert np.max(np.abs(rn.coef[1:])) == pytest.approx(2.0, rel=1e-6)  # binds
        np.testing.assert_allclose(r.coef, np.r_[rn.coef[0], rn.coef[1:] / nj], rtol=1e-5, atol=1e-8)
        assert r.fitness == pytest.approx(rn.fitness, rel=1e-7)


@pytest.mark.parametrize("norm", ["max_abs", "range"])
def test_modeabc_coef_norm_matches_per_feature_linprog_cold_and_warm(norm):
    """coef_norm inside the LP: |beta_j| <= b / n_j with n_j from the feature's values on the
    training states, checked against linprog with those per-feature bounds, cold and after warm
    one-column changes (which move only that feature's bound)."""
    data, feats, params, col, rng = random_problem(8, N=60, q=6, K=30)
    mult = np.array([1.0, 30.0, 0.01, 5.0, 1.0, 0.2])
    F = {n: v * mult for n, v in feats(["current", "next", "goal", "support"]).items()}
    f = make("modeabc", support="support", coef_bound=0.3, coef_norm=norm)
    f.bind(data)
    bound_hit = False
    for step in range(5):
        Fc = F["current"]
        nj = np.abs(Fc).max(axis=0) if norm == "max_abs" else Fc.max(axis=0) - Fc.min(axis=0)
        r = f.fit(F)
        ref = linprog_417(f, F, coef_bound=0.3 / nj)
        assert ref.status == 0
        assert r.feasible and r.info["warm"] == (step > 0)
        assert r.fitness == pytest.approx(ref.fun / 60, rel=1e-7, abs=1e-10)
        assert np.all(np.abs(r.coef[1:]) * nj <= 0.3 * (1 + 1e-9))
        bound_hit |= bool(np.any(np.abs(r.coef[1:]) * nj >= 0.3 * (1 - 1e-6)))
        j = int(rng.integers(1, 6))
        params[j] = (rng.normal(size=2), rng.normal())
        for n in F:
            F[n][:, j] = mult[j] * col(params[j], data.point_sets[n])
    assert bound_hit and f.n_warm == 4 and f.n_cold == 1


def test_infeasible_condition_b_gives_inf_then_recovers():
    data, feats, params, col, rng = random_problem(4, N=30, q=3, K=10)
    for name, over in (("modeab", {}), ("modeab", {"qp_solver": "highs"}), ("modeabc", {"condition_b": "hard"})):
        f = make(name, support="support", **over)
        f.bind(data)
        F = feats(f.needs)
        ok = f.fit(F)
        assert ok.feasible
        # contradictory: V(x) - V(0) = b x_1 <= omega needs b < 0 at x_1 > 0 and b > 0 at x_1 < 0
        lin = {n: np.c_[data.point_sets[n][:, :1]] for n in f.needs}
        bad = f.fit(lin)
        assert bad.fitness == np.inf and not bad.feasible and "infeasible" in bad.reason
        # a feature constant on support and goal makes condition B rows zero: 0 <= omega < 0
        const = {n: np.ones((len(data.point_sets[n]), 1)) for n in f.needs}
        bad = f.fit(const)
        assert bad.fitness == np.inf and not bad.feasible and "infeasible" in bad.reason
        nan = {n: v.copy() for n, v in F.items()}
        nan["next"][0, 0] = np.inf
        bad = f.fit(nan)
        assert bad.fitness == np.inf and "non-finite" in bad.reason
        again = f.fit(F)
        assert again.feasible and again.fitness == pytest.approx(ok.fitness, rel=1e-8)
        if name == "modeabc":
            assert again.fitness == pytest.approx(linprog_417(f, F).fun / 30, rel=1e-7)


def test_condition_b_penalty_is_exact_when_feasible_and_graded_when_not():
    data, feats, *_ = random_problem(4, N=30, q=3, K=10)
    hard = make("modeabc", support="support", condition_b="hard")
    soft = make("modeabc", support="support", condition_b="penalty", w_b=1e4)
    for f in (hard, soft):
        f.bind(data)
    F = feats(hard.needs)
    rh, rs = hard.fit(F), soft.fit(F)
    assert rh.feasible and rs.feasible
    assert rs.fitness == pytest.approx(rh.fitness, rel=1e-8)  # exact penalty: same optimum
    np.testing.assert_allclose(rs.coef, rh.coef, rtol=1e-6, atol=1e-8)
    # infeasible B (V = b x_1 cannot be below V(0) on both sides): finite, graded, flagged
    lin = {n: np.c_[data.point_sets[n][:, :1]] for n in soft.needs}
    r = soft.fit(lin)
    assert np.isfinite(r.fitness) and not r.feasible and "condition B" in r.reason
    Gb = data.point_sets["support"][:, :1] - data.point_sets["goal"][0, :1]
    viol = np.maximum(Gb[:, 0] * r.coef[1] - soft.config.omega, 0.0)
    assert r.info["condition_b_penalty"] == pytest.approx(1e4 * viol.sum(), rel=1e-9)
    assert r.fitness == pytest.approx((r.info["objective"] + r.info["condition_b_penalty"]) / 30, rel=1e-12)
    assert r.fitness > rs.fitness  # the feasible model is preferred


def test_deepcopy_drops_live_lp_and_rebuilds():
    import copy
    data, feats, *_ = random_problem(6, N=30, q=3, K=10)
    f = make("modeabc", support="support", condition_b="hard")
    f.bind(data)
    F = feats(f.needs)
    r = f.fit(F)
    g = copy.deepcopy(f)
    assert len(g.models._models) == 0
    rg = g.fit(F)
    assert not rg.info["warm"] and rg.fitness == pytest.approx(r.fitness, rel=1e-10)
    assert f.fit(F).info["warm"]  # the original keeps its model


def test_interleaved_feature_counts_keep_their_warm_models():
    data, feats, params, col, rng = random_problem(7, N=40, q=4, K=10)
    f = make("modeabc", support="support", condition_b="hard")
    f.bind(data)
    F = feats(f.needs)
    single = {n: v[:, :1].copy() for n, v in F.items()}
    r4, r1 = f.fit(F), f.fit(single)
    assert not r4.info["warm"] and not r1.info["warm"]
    for step in range(3):
        j = 1 + step
        params[j] = (rng.normal(size=2), rng.normal())
        for n in F:
            F[n][:, j] = col(params[j], data.point_sets[n])
        ra = f.fit(F, changed=j)
        single = {n: v[:, j:j + 1].copy() for n, v in F.items()}  # a single-node fit (q = 1)
        rb = f.fit(single, changed=0)
        assert ra.info["warm"] and rb.info["warm"]
        assert ra.fitness == pytest.approx(linprog_417(f, F).fun / 40, rel=1e-7)
        ref = linprog_417(f, single)
        if ref.status == 2:  # a single ridge feature rarely satisfies condition B
            assert rb.fitness == np.inf and not rb.feasible
        else:
            assert rb.fitness == pytest.approx(ref.fun / 40, rel=1e-7)
        # and the q = 4 model is still warm afterwards
        assert f.fit(F).info["warm"]
    # no features at all: condition B (0 <= omega) is infeasible, no exception
    empty = {n: np.zeros((len(v), 0)) for n, v in F.items()}
    r0 = f.fit(empty)
    assert r0.fitness == np.inf and not r0.feasible and len(r0.coef) == 1


def test_time_limit_is_per_solve_not_cumulative():
    # HiGHS counts time_limit over the life of a Highs object; a long SNGP run re-solves one
    # LP thousands of times. With a 0.2 s limit (a solve of this tiny LP takes ~1 ms; the margin
    # keeps a loaded machine from failing single solves), 1.5 s of re-solves must stay optimal.
    import time

    data, feats, *_ = random_problem(6, N=30, q=3, K=10)
    f = make("modeabc", support="support", time_limit=0.2, warm_start=False)
    f.bind(data)
    F = feats(f.needs)
    t0, results = time.perf_counter(), []
    while time.perf_counter() - t0 < 1.5:
        results.append(f.fit(F))
    assert len(results) > 10 and all(r.feasible and np.isfinite(r.fitness) for r in results)


def cold_modeabc(data, **over):
    """A bound ModeABC fitter on the support points that solves every LP cold."""
    f = make("modeabc", support="support", warm_start=False, **over)
    f.bind(data)
    return f


def test_iteration_cap_fails_a_candidate_on_any_machine():
    # The cap that fails a stalled candidate counts simplex iterations, not seconds: a cold solve
    # needing more than iteration_limit iterations fails (worst fitness) however fast the machine,
    # and the same fit without the cap is optimal.
    data, feats, *_ = random_problem(7, N=60, q=4, K=30)
    free = cold_modeabc(data, iteration_limit=None)
    F = feats(free.needs)
    ok = free.fit(F)
    assert ok.feasible and np.isfinite(ok.fitness)
    need = free.models.get(4)[0].h.getInfo().simplex_iteration_count
    assert need > 2
    capped = cold_modeabc(data, iteration_limit=need - 1)
    bad = capped.fit(F)
    assert not bad.feasible and bad.fitness == np.inf
    enough = cold_modeabc(data, iteration_limit=2 * need)
    assert enough.fit(F).fitness == ok.fitness


def test_warm_solves_have_no_wall_clock_cap_of_their_own():
    # A warm re-solve used to stop after 1 s of wall clock, so on a loaded machine a slow warm
    # solve took the cold path and the evolution another course. Only the configured safety net
    # (here: none) may bound a solve in time; the warm cap is an iteration count.
    from esrl.fitters.lp import RowLP

    data, feats, *_ = random_problem(8, N=40, q=3, K=10)
    f = make("modeabc", support="support", time_limit=1e9)
    f.bind(data)
    F = feats(f.needs)
    f.fit(F)
    F2 = {k: v.copy() for k, v in F.items()}
    for k in F2:
        F2[k][:, 1] = np.tanh(F2[k][:, 1] * 1.3)
    r = f.fit(F2, changed=1)
    assert r.info["warm"]
    h = f.models.get(3)[0].h
    assert h.getOptionValue("time_limit")[1] >= 1e9 - 1  # moved forward by the full safety net
    assert h.getOptionValue("simplex_iteration_limit")[1] == RowLP.WARM_ITERATION_LIMIT


def test_a_solve_stopped_by_the_clock_fails_and_warns(caplog):
    # The wall-clock limit is only a safety net; when it does stop a solve, the fit depends on
    # machine load from there, and the user is told so: once per fit (a sweep's worker process
    # runs many fits, each of which must warn), with every stopped solve counted.
    import logging

    from esrl.fitters import lp

    data, feats, *_ = random_problem(9, N=60, q=4, K=30)
    f = cold_modeabc(data, time_limit=1e-9)
    with caplog.at_level(logging.WARNING, logger="esrl.fitters.lp"):
        for _fit in range(2):
            since = lp.start_fit()
            r = f.fit(feats(f.needs))
            f.fit(feats(f.needs))
            assert lp.time_limit_hits(since) == 2
    assert not r.feasible and r.fitness == np.inf and "kTimeLimit" in r.reason
    warned = [m for m in caplog.messages if "not reproducible" in m]
    assert len(warned) == 2 and "1e-09 s" in warned[0]


def test_final_refits_fall_back_past_the_iteration_cap():
    # Inside robust_solves (final refits, whose failure would lose the evolved model) a cold solve
    # that ran into the cap gets HiGHS' fallbacks without a cap, and finds the uncapped optimum.
    from esrl.fitters.lp import robust_solves

    data, feats, *_ = random_problem(10, N=60, q=4, K=30)
    free = cold_modeabc(data, iteration_limit=None)
    F = feats(free.needs)
    ok = free.fit(F)
    capped = cold_modeabc(data, iteration_limit=1)
    assert not capped.fit(F).feasible
    with robust_solves():
        r = capped.fit(F)
    assert r.feasible and r.fitness == pytest.approx(ok.fitness, rel=1e-9)
    np.testing.assert_allclose(r.coef, ok.coef, rtol=1e-6, atol=1e-9)
    assert not capped.fit(F).feasible  # and the cap holds again outside


def test_final_refit_fallbacks_start_from_a_fresh_load_and_have_caps_of_their_own(monkeypatch):
    # A failed cold solve in robust mode is retried on a fresh load of the LP first (the scaling
    # HiGHS computed when the model was passed goes stale as rows are replaced); every fallback
    # has a fixed iteration cap, so which one succeeds does not depend on machine speed.
    from esrl.fitters.lp import RowLP, robust_solves

    data, feats, *_ = random_problem(10, N=60, q=4, K=30)
    F = feats(cold_modeabc(data).needs)
    ok = cold_modeabc(data, iteration_limit=None).fit(F)
    reloads = []
    real = RowLP._reload
    monkeypatch.setattr(RowLP, "_reload", lambda self: (reloads.append(1), real(self)))
    capped = cold_modeabc(data, iteration_limit=1)
    with robust_solves():
        r = capped.fit(F)
    assert r.feasible and r.fitness == pytest.approx(ok.fitness, rel=1e-9)
    assert len(reloads) == 1  # the first fallback (the same solver, reloaded) solved it
    # with one iteration per fallback (and per interior-point run) every fallback fails, quickly
    monkeypatch.setattr(RowLP, "FALLBACK_ITERATIONS", {"simplex_iteration_limit": 1, "ipm_iteration_limit": 1})
    reloads.clear()
    with robust_solves():
        r = capped.fit(F)
    assert not r.feasible and len(reloads) == len(RowLP.FALLBACKS)
    h = capped.models.get(4)[0].h  # and the options are the fitter's own again afterwards
    assert h.getOptionValue("ipm_iteration_limit")[1] == RowLP.DEFAULTS["ipm_iteration_limit"]
    assert h.getOptionValue("solver")[1] == "choose"
