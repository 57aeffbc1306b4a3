"""SNGP restarts and closed-loop model selection (``restarts``, ``select``, ``restart_until``;
beyond the thesis, see esrl/regressors/sngp/select.py)."""
from __future__ import annotations

import numpy as np
import pytest

from esrl.derivers.base import Deriver
from esrl.envs.base import Env, EnvConfig
from esrl.fitters.base import FitData
from esrl.registry import ConfigError
from esrl.regressors.sngp.plugin import SNGPConfig, SNGPRegressor, restart_seed, select_run
from esrl.regressors.sngp.select import VALIDATION_TAG, make_check, rank_key, validation_states
from sngp_helpers import LSFitter, quadratic_data

TAIL = ["add", "sub", "mul", "square"]
HEAD = ["add", "sub", "mul"]


def _cfg(**kw):
    return SNGPConfig(**{"population_size": 120, "tail_functions": TAIL, "head_functions": HEAD,
                         "log_interval_s": None, "version": "v2", "threads": 1, "generations": 60,
                         "max_features": 4, **kw})


# --- a 1-D env and a deriver with hand-computable closed loops ------------------------------------
class LineEnv(Env):
    """x' = x + u on [-1, 1], goal 0, reward -|x'|; no wrapping (Env.__init__ bypassed)."""

    state_names = ("x",)
    action_names = ("u",)

    def __init__(self):
        self.config = EnvConfig(dt=1.0)
        self.state_low, self.state_high = np.array([-1.0]), np.array([1.0])
        self.action_low, self.action_high = np.array([-2.0]), np.array([2.0])
        self.goal, self.goal_action = np.array([0.0]), np.zeros(1)
        self.init_low, self.init_high = self.state_low.copy(), self.state_high.copy()
        self.wrap_mask = np.zeros(1, dtype=bool)
        self.dt = 1.0

    def integrate(self, x, u):
        return x + u

    def reward(self, x, u, x_next):
        return -np.abs(np.asarray(x_next)[:, 0])


class Gain:
    """A stand-in V model: the deriver below plays u = -gain x."""

    def __init__(self, gain):
        self.gain = gain
        self.actions = None

    def value(self, x):
        return -np.abs(np.asarray(x)[:, 0])


class GainDeriver(Deriver):
    requires = frozenset({"value"})

    def __init__(self):
        super().__init__(None)

    def check_model(self, model):
        pass

    def act(self, x):
        return -self.model.gain * np.asarray(x)


def test_validation_states_are_a_tagged_seeded_draw():
    env = LineEnv()
    x = validation_states(env, 50, 7)
    ref = np.random.default_rng([7, VALIDATION_TAG]).uniform(-1.0, 1.0, size=(50, 1))
    np.testing.assert_array_equal(x, ref)
    # not the draw of the plain seed (the evaluation states use default_rng(eval.initial_state_seed))
    assert not np.array_equal(x, env.sample_initial_states(50, 7))


def test_check_counts_successes_and_returns_hand_derived():
    """gain 1: x_1 = 0 from every state -> success 1, return 0. gain 0: x stays x_0, success iff
    |x_0| <= 0.05 * 2 = 0.1, return -T |x_0|. gain 0.5: x_k = x_0 / 2^k, |x_k| <= 0.1 for the
    last 5 of T = 10 states (k >= 6) iff |x_0| <= 6.4 (always); return -sum_{k=1..10} |x_0| 2^-k."""
    env = LineEnv()
    T, window, band = 10, 5, 0.05
    check = make_check(env, GainDeriver(), T, window, band, n=400, seed=3)
    x0 = check.states[:, 0]
    s1 = check(Gain(1.0))
    assert s1 == {"success": 1.0, "mean_return": 0.0}
    s0 = check(Gain(0.0))
    assert s0["success"] == pytest.approx(np.mean(np.abs(x0) <= 0.1))
    assert 0 < s0["success"] < 0.2
    assert s0["mean_return"] == pytest.approx(-T * np.mean(np.abs(x0)))
    sh = check(Gain(0.5))
    assert sh["success"] == 1.0
    assert sh["mean_return"] == pytest.approx(-np.mean(np.abs(x0)) * sum(0.5 ** k for k in range(1, T + 1)))
    assert rank_key(s1) > rank_key(sh) > rank_key(s0)


def test_check_refuses_evaluation_states():
    env = LineEnv()
    x = validation_states(env, 20, 1)
    with pytest.raises(ValueError, match="share a state with the evaluation states"):
        make_check(env, GainDeriver(), 10, 5, 0.05, n=20, seed=1, eval_states=np.vstack([x[3:4], [[0.5]]]))
    make_check(env, GainDeriver(), 10, 5, 0.05, n=20, seed=1, eval_states=env.sample_initial_states(100, 1))


def test_restart_seed_and_select_run():
    assert restart_seed(5, 0) == 5
    s1, s2 = restart_seed(5, 1), restart_seed(5, 2)
    assert len({5, s1, s2}) == 3 and s1 == restart_seed(5, 1) and 0 <= s1 < 2 ** 63
    assert restart_seed(6, 1) != s1
    runs = [{"fitness": 3.0}, {"fitness": 1.0}, {"fitness": 2.0}, {"fitness": 1.0}]
    assert select_run(runs, [], "fitness") == 1  # lowest fitness, the earlier of a tie
    scores = [{"success": 0.5, "mean_return": -1.0}, {"success": 0.9, "mean_return": -50.0},
              {"success": 0.9, "mean_return": -20.0}, {"success": 0.2, "mean_return": -0.1}]
    assert select_run(runs, scores, "closed_loop") == 2  # success first, then the return
    tie = [{"success": 0.9, "mean_return": -20.0}] * 4
    assert select_run(runs, tie, "closed_loop") == 1  # then the lower fitness, then the earlier run
    assert select_run([{"fitness": float("nan")}, {"fitness": 4.0}], [], "fitness") == 1


def test_restarts_by_fitness_contain_the_plain_run():
    X, y, data = quadratic_data(seed=2)
    plain = SNGPRegressor(_cfg()).fit(data, LSFitter(), seed=4)
    multi = SNGPRegressor(_cfg(restarts=3)).fit(data, LSFitter(), seed=4)
    fits = [r["fitness"] for r in multi.info["restarts"]]
    assert len(fits) == 3 and fits[0] == plain.fitness  # restart 0 is the plain run, bit for bit
    assert multi.fitness == min(fits) and multi.info["selected_restart"] == int(np.argmin(fits))
    assert len(set(fits)) > 1  # the other restarts are other runs
    # the returned model is the selected restart's: its MSE on the data is that run's fitness
    assert float(np.mean((multi.model.value(X) - y) ** 2)) == pytest.approx(min(fits), rel=1e-9)
    again = SNGPRegressor(_cfg(restarts=3)).fit(data, LSFitter(), seed=4)
    assert again.info["restarts"] == multi.info["restarts"] and again.info["model"] == multi.info["model"]
    assert "restarts" not in plain.info


def test_closed_loop_selection_and_early_stop():
    """A fake check scores the restarts 0.2, 1.0, 0.5: with restart_until 0.95 the second run
    stops the restarts and is kept although the first may have the lower fitness."""
    X, y, data = quadratic_data(seed=2)
    reg = SNGPRegressor(_cfg(restarts=3, select="closed_loop", restart_until=0.95))
    marks = iter([0.2, 1.0, 0.5])
    seen = []

    def fake(model):
        seen.append(model)
        return {"success": next(marks), "mean_return": -1.0}

    reg._check = fake
    res = reg.fit(data, LSFitter(), seed=4)
    assert len(seen) == 2 and len(res.info["restarts"]) == 2
    assert res.info["selected_restart"] == 1 and res.model is seen[1]
    assert res.info["validation"] == {"success": 1.0, "mean_return": -1.0}
    # without restart_until all three run and the best score (1.0) wins
    reg2 = SNGPRegressor(_cfg(restarts=3, select="closed_loop"))
    marks2 = iter([0.2, 1.0, 0.5])
    reg2._check = lambda m: {"success": next(marks2), "mean_return": -1.0}
    res2 = reg2.fit(data, LSFitter(), seed=4)
    assert len(res2.info["restarts"]) == 3 and res2.info["selected_restart"] == 1


def test_closed_loop_needs_the_pipeline_check():
    X, y, data = quadratic_data(seed=2)
    with pytest.raises(ConfigError, match="select = closed_loop needs the closed-loop check"):
        SNGPRegressor(_cfg(select="closed_loop")).fit(data, LSFitter(), seed=0)
    reg = SNGPRegressor(_cfg())
    reg.bind_closed_loop(LineEnv(), GainDeriver(), 10, 5, 0.05)  # select=fitness: nothing bound
    assert reg._check is None


def test_restart_config_validation():
    with pytest.raises(ConfigError, match="restarts = 0 is invalid"):
        SNGPConfig(restarts=0)
    with pytest.raises(ConfigError, match="select = 'return' is invalid; valid: fitness, closed_loop"):
        SNGPConfig(select="return")
    with pytest.raises(ConfigError, match="select_states = 0 is invalid"):
        SNGPConfig(select_states=0)
    with pytest.raises(ConfigError, match="restart_until = 0.9 needs select = closed_loop"):
        SNGPConfig(restart_until=0.9)
    with pytest.raises(ConfigError, match="restart_until = 1.5 is invalid"):
        SNGPConfig(select="closed_loop", restart_until=1.5)
    c = SNGPConfig()
    assert (c.restarts, c.select, c.restart_until) == (1, "fitness", None)  # the thesis: one run


class FallbackGainDeriver(GainDeriver):
    """Plays u = -gain x with the gain of ``model.fallback_model`` (like fuzzy_baseline, which
    ignores the fitted candidate and uses the numeric V the pipeline attaches)."""

    def act(self, x):
        return -self.model.fallback_model.gain * np.asarray(x)


def test_check_gives_candidates_the_fallback_model():
    """The check attaches the numeric V as the pipeline attaches it to the kept model: a candidate
    of gain 0 simulated through its fallback of gain 1 reaches 0 in one step (success 1, return 0);
    a candidate that carries its own fallback (gain 0: x stays x_0) keeps it."""
    env = LineEnv()
    check = make_check(env, FallbackGainDeriver(), 10, 5, 0.05, n=200, seed=3, fallback_model=Gain(1.0))
    assert check(Gain(0.0)) == {"success": 1.0, "mean_return": 0.0}
    own = Gain(1.0)
    own.fallback_model = Gain(0.0)
    x0 = check.states[:, 0]
    assert check(own)["mean_return"] == pytest.approx(-10 * np.mean(np.abs(x0)))
    # a deriver that ignores the candidate scores all restarts alike: the ranking falls to the fitness
    runs = [{"fitness": 2.0}, {"fitness": 1.0}, {"fitness": 3.0}]
    scores = [check(Gain(g)) for g in (0.0, 0.3, 0.9)]
    assert scores[0] == scores[1] == scores[2] and select_run(runs, scores, "closed_loop") == 1


def test_model_cache_key_includes_the_closed_loop_only_when_it_selects():
    """Table 3.5 shares one gproxy fit between the fuzzy_baseline and raw jobs of a seed through the
    model cache. With select = closed_loop the kept restart depends on the deriver the check
    simulates, so the two jobs must not share it; with select = fitness the key is the plain one."""
    import hashlib

    from omegaconf import OmegaConf

    from esrl.pipeline import _model_cache_path

    def cfg(deriver, select, t_sim=3.0, n_states=100):
        return OmegaConf.create({
            "env": {"name": "magman", "dt": 0.01}, "learner": {"name": "fuzzy_vi", "gamma": 0.99},
            "sr_data": {"states": "grid"}, "regressor": {"name": "sngp", "select": select, "restarts": 3},
            "fitter": {"name": "gproxy"}, "seed": 4, "output": {"model_cache_dir": "/c"},
            "deriver": {"name": deriver, "gamma": "${learner.gamma}"},
            "eval": {"t_sim": t_sim, "success_steps": 25, "success_band": 0.05, "n_initial_states": n_states}})

    fit = SNGPRegressor(_cfg(restarts=3))
    sel = SNGPRegressor(_cfg(restarts=3, select="closed_loop"))
    assert not fit.selects_closed_loop and sel.selects_closed_loop
    plain = {"env": {"name": "magman", "dt": 0.01}, "learner": {"name": "fuzzy_vi", "gamma": 0.99},
             "sr_data": {"states": "grid"}, "regressor": {"name": "sngp", "select": "fitness", "restarts": 3},
             "fitter": {"name": "gproxy"}, "seed": 4}
    digest = hashlib.sha256(OmegaConf.to_yaml(OmegaConf.create(plain)).encode()).hexdigest()[:24]
    a = _model_cache_path(cfg("raw", "fitness"), fit)
    assert a == _model_cache_path(cfg("fuzzy_baseline", "fitness"), fit) == _model_cache_path(cfg("raw", "fitness"))
    assert a.name == digest  # the thesis setting's key is the one of earlier sessions
    raw, fb = _model_cache_path(cfg("raw", "closed_loop"), sel), _model_cache_path(cfg("fuzzy_baseline", "closed_loop"), sel)
    assert raw != fb
    assert _model_cache_path(cfg("raw", "closed_loop", t_sim=2.0), sel) != raw  # the check's episode length
    assert _model_cache_path(cfg("raw", "closed_loop", n_states=50), sel) == raw  # not the evaluation states
    dims = cfg("raw", "closed_loop")
    dims.eval.success_dims = [0]
    assert _model_cache_path(dims, sel) != raw  # the check's success test (eval.success_dims)
    dims.eval.success_dims = None
    assert _model_cache_path(dims, sel) == raw  # unset: the key without it
