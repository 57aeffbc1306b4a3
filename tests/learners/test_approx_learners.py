"""learner=approx_vi / approx_pi (Algorithm 6 with a regressor and fitter in the loop, issue 5).

Known answers: with regressor=fuzzy_bf on the grid whose nodes are the sample states, the value
form interpolates the Bellman backup exactly (approx_vi = fuzzy V-iteration (1.6)) and the
Bellman form solves (I - gamma P_pi) theta = r_pi exactly (approx_pi = Howard policy iteration),
so both must reach the fixed point theta* of learner=fuzzy_vi. Tolerance: a sup-norm change
||V_k - V_{k-1}|| < eps of a gamma-contraction gives ||V_k - theta*|| <= gamma eps / (1 - gamma);
fuzzy_vi's result obeys the same bound, so the two differ by at most 2 gamma eps / (1 - gamma)
(plus least-squares rounding, ~1e-10 here).
"""
import numpy as np
import pytest

import esrl
from esrl import ConfigError
from esrl.models.symbolic import SymbolicV
from esrl.regressors.fuzzy_bf import FuzzyBFV
from fuzzy_vi_fakes import Chain, ToyPendulum


def chain_values(L, gamma, cost):
    return np.array([-sum(gamma ** t * ((k - t) + cost) for t in range(k)) for k in range(L + 1)])


def tiny_sngp(**kw):
    cfg = dict(version="v2", population_size=40, generations=4, epochs=1, threads=1, max_features=4,
               max_depth=3, tail_functions=["add", "sub", "mul", "square"], log_interval_s=None)
    cfg.update(kw)
    return cfg


@pytest.mark.parametrize("name", ["approx_vi", "approx_pi"])
def test_chain_closed_form(name):
    L, gamma, cost, eps = 6, 0.8, 0.1, 1e-9
    env = Chain(L, cost)
    res = esrl.make("learner", name, counts=[L + 1], actions=[[-1, 0, 1]], gamma=gamma, epsilon=eps,
                    max_iterations=500, regressor="fuzzy_bf",
                    regressor_config={"counts": [L + 1]}).learn(env, 0)
    assert isinstance(res.model, FuzzyBFV) and res.info["converged"]
    X = np.arange(L + 1.0)[:, None]
    tol = 2 * gamma * eps / (1 - gamma) + 1e-9
    np.testing.assert_allclose(res.model.value(X), chain_values(L, gamma, cost), atol=tol)
    np.testing.assert_array_equal(res.model.actions, [[-1.0], [0.0], [1.0]])


@pytest.mark.parametrize("name", ["approx_vi", "approx_pi"])
def test_fuzzy_bf_reaches_the_fuzzy_vi_fixed_point(name):
    env = ToyPendulum()
    counts, gamma, eps = [9, 7], 0.8, 1e-7
    ref = esrl.make("learner", "fuzzy_vi", counts=counts, actions=[[-2, 0, 2]], gamma=gamma,
                    epsilon=eps).learn(env, 0).model
    res = esrl.make("learner", name, counts=counts, actions=[[-2, 0, 2]], gamma=gamma, epsilon=eps,
                    max_iterations=500, regressor="fuzzy_bf", regressor_config={"counts": counts}).learn(env, 0)
    assert res.info["converged"] and res.info["stop"] == "converged"
    X = ref.centers
    err = np.max(np.abs(res.model.value(X) - ref.value(X)))
    assert err <= 2 * gamma * eps / (1 - gamma) + 1e-9, err
    if name == "approx_pi":  # policy iteration: a handful of evaluations, ending with no change
        assert res.info["iterations"] < 20 and res.info["policy_changes"][-1] == 0
    else:  # value iteration: as many sweeps as fuzzy V-iteration needs
        assert res.info["iterations"] > 30


def test_stops_when_the_change_is_below_epsilon():
    env = ToyPendulum()
    kw = dict(counts=[7, 5], actions=[[-2, 0, 2]], gamma=0.8, regressor="fuzzy_bf",
              regressor_config={"counts": [7, 5]})
    res = esrl.make("learner", "approx_vi", epsilon=1e-3, max_iterations=500, **kw).learn(env, 0)
    ch = res.info["change"]
    assert res.info["iterations"] == len(ch) == len(res.info["fitness"]) == len(res.info["policy_changes"])
    assert ch[-1] < 1e-3 and all(c >= 1e-3 for c in ch[:-1])
    assert res.info["converged"] and res.info["final_change"] == ch[-1]
    capped = esrl.make("learner", "approx_vi", epsilon=1e-3, max_iterations=3, **kw).learn(env, 0)
    assert capped.info["iterations"] == 3 and not capped.info["converged"]
    assert capped.info["stop"] == "max_iterations"
    np.testing.assert_allclose(capped.info["change"], ch[:3])


def test_sngp_warm_start_continues_from_the_previous_population(monkeypatch):
    import esrl.regressors.sngp.plugin as plugin

    seen = []
    real = plugin.run_schedule

    def spy(ctx, *args):
        best, info, archive = real(ctx, *args)
        seen.append({"warm": args[-1], "final": best.state})
        return best, info, archive

    monkeypatch.setattr(plugin, "run_schedule", spy)
    env = Chain(4)
    kw = dict(counts=[5], actions=[[-1, 0, 1]], gamma=0.8, epsilon=1e-12, max_iterations=3, regressor="sngp",
              regressor_config=tiny_sngp())
    res = esrl.make("learner", "approx_pi", fitter="modeabc", **kw).learn(env, 7)
    assert isinstance(res.model, SymbolicV) and res.info["iterations"] == 3
    assert seen[0]["warm"] is None
    assert seen[1]["warm"] is seen[0]["final"] and seen[2]["warm"] is seen[1]["final"]
    assert seen[1]["warm"]["format"] == "esrl.sngp_population/1"
    seen.clear()
    esrl.make("learner", "approx_pi", warm_start=False, **kw).learn(env, 7)
    assert [s["warm"] for s in seen] == [None, None, None]


def test_bad_config_fails_before_any_work():
    cases = [
        (dict(regressor="nope"), "'nope'"),
        (dict(fitter="nope"), "'nope'"),
        (dict(fitter="modeabc"), "fitter = 'modeabc'"),
        (dict(fitter_config={"target": "bellman"}), "target = 'bellman'"),
        (dict(regressor="sngp", regressor_config={"population_size": 3}), "population_size = 3"),
        (dict(fitter_config={"lasso_alpha": -1.0}), "lasso_alpha = -1.0"),
        (dict(gamma=1.0), "gamma = 1.0"),
        (dict(epsilon=0.0), "epsilon = 0.0"),
        (dict(counts=[5, 1]), "counts[1] = 1"),
        (dict(states="lattice"), "'lattice'"),
    ]
    for kw, needle in cases:
        with pytest.raises(ConfigError, match=needle.replace("[", r"\[").replace("]", r"\]")):
            esrl.make("learner", "approx_vi", **kw)
    with pytest.raises(ConfigError, match="target = 'value'"):
        esrl.make("learner", "approx_pi", fitter_config={"target": "value"})
    with pytest.raises(ConfigError, match="test"):  # horizon needs test trajectories
        esrl.make("learner", "approx_pi", fitter="horizon")
    env = ToyPendulum()
    for kw, needle in [(dict(counts=[5]), r"counts = \[5\] has 1 entries"),
                       (dict(regressor_config={"counts": [5, 5, 5]}), r"regressor_config.counts = \[5, 5, 5\]"),
                       (dict(actions=[[-3.0, 0.0]]), "-3")]:
        learner = esrl.make("learner", "approx_pi", **kw)
        with pytest.raises(ConfigError, match=needle):
            learner.check_env(env)
    assert env.n_steps == 0


def _compose(overrides):
    from hydra import compose, initialize_config_module
    from hydra.core.global_hydra import GlobalHydra

    from esrl.schema import register_schema

    register_schema()
    esrl.registry.load_all_plugins()
    GlobalHydra.instance().clear()
    with initialize_config_module(config_module="esrl.conf", version_base="1.3"):
        return compose("config", overrides=overrides)


@pytest.mark.parametrize("deriver", ["baseline", "qspd"])
def test_pipeline_takes_the_symbolic_model_straight_to_the_deriver(deriver, tmp_path):
    from esrl.pipeline import prepare, run

    cfg = _compose(["combo=ch4/approx_pi_sngp_modeabc", "env.dt=0.05", f"deriver={deriver}",
                    "deriver.gamma=${learner.gamma}", "learner.counts=[5,5]", "learner.actions=[[-2,0,2]]",
                    "learner.max_iterations=2", "learner.regressor_config.population_size=40",
                    "learner.regressor_config.generations=3", "learner.regressor_config.max_features=4",
                    "eval.n_initial_states=2", "eval.t_sim=0.5", "eval.success_steps=2",
                    "output.log_trajectories=false", "output.progress_bar=false", "replicate=0"])
    p = prepare(cfg)
    assert p.learner.plugin_name == "approx_pi" and p.regressor is None
    assert "grad" in p.learner.model_capabilities
    m = run(cfg, tmp_path)
    assert m["status"] == "ok" and m["symbolic_model"] is True and m["deriver"] == deriver
    assert m["learner_info"]["iterations"] == 2 and m["aggregate"]["n_trajectories"] == 2
    assert (tmp_path / "model.json").exists()


def test_a_fit_without_a_usable_model_keeps_the_previous_v(monkeypatch):
    from esrl.learners.approx import ApproxLearner

    real = ApproxLearner.make_regressor
    calls = []

    class Flaky:
        def __init__(self, inner):
            self.inner = inner

        def fit(self, data, fitter, seed, warm_start=None):
            res = self.inner.fit(data, fitter, seed, warm_start=warm_start)
            calls.append(res)
            if len(calls) == 2:
                res.fitness = float("inf")
            return res

    monkeypatch.setattr(ApproxLearner, "make_regressor", lambda self: Flaky(real(self)))
    env = Chain(4)
    res = esrl.make("learner", "approx_pi", counts=[5], actions=[[-1, 0, 1]], gamma=0.8, epsilon=1e-9,
                    max_iterations=20, regressor_config={"counts": [5]}).learn(env, 0)
    assert res.info["failed_fits"] == 1 and np.isnan(res.info["change"][1]) and res.info["converged"]
    assert res.info["fitness"][1] == float("inf") and np.isfinite(res.info["final_fitness"])
    np.testing.assert_allclose(res.model.value(np.arange(5.0)[:, None]), chain_values(4, 0.8, 0.1), atol=1e-7)
