"""SNGP ``input_scale = "extent"``: the evolution runs on variables mapped onto [-1, 1] and the
returned model is exact in the raw variables."""
from __future__ import annotations

import numpy as np
import pytest

from esrl.fitters.base import FitData
from esrl.registry import ConfigError
from esrl.regressors.sngp.graph import build_model, make_dict, scaled_inputs, unscale_inputs
from esrl.regressors.sngp.plugin import SNGPConfig, SNGPRegressor, input_scaling
from sngp_helpers import LSFitter

TAIL = ["add", "sub", "mul", "square", "cube", "logistic3"]
HEAD = ["add", "sub", "mul", "div"]


def test_input_scaling_hand_derived():
    Xc = np.array([[-np.pi, -30.0, 2.0, 5.0], [np.pi, 30.0, 6.0, 5.0], [0.0, 10.0, 3.0, 5.0]])
    c, inv = input_scaling(Xc)
    np.testing.assert_allclose(c, [0.0, 0.0, 4.0, 0.0], atol=1e-15)
    np.testing.assert_allclose(inv, [1 / np.pi, 1 / 30, 0.5, 1.0])  # a constant column: scale 1
    Z = scaled_inputs(Xc, c, inv)
    np.testing.assert_allclose(Z[:, :3], [[-1, -1, -1], [1, 1, 1], [0, 1 / 3, -0.5]], atol=1e-15)
    # a warm start keeps the scaling it was evolved with
    c2, inv2 = input_scaling(Xc, {"input_center": [1, 2, 3, 4], "input_inv_scale": [5, 6, 7, 8]})
    assert c2.tolist() == [1, 2, 3, 4] and inv2.tolist() == [5, 6, 7, 8]


def test_unscale_inputs_hand_derived():
    """Model 1 + 2 z0 z1 - 3 square(z0) with z = (x - [1, -2]) * [0.5, 0.25]: at x = (3, 2),
    z = (1, 1): 1 + 2 - 3 = 0; at x = (5, -2), z = (2, 0): 1 + 0 - 12 = -11."""
    nodes = [["var", 0], ["var", 1], ["mul", [0, 1]], ["square", [0]]]
    d = make_dict(2, nodes, [2, 3], [1.0, 2.0, -3.0], 0.5)
    u = unscale_inputs(d, [1.0, -2.0], [0.5, 0.25])
    m = build_model(u)
    np.testing.assert_allclose(m.value(np.array([[3.0, 2.0], [5.0, -2.0]])), [0.0, -11.0], atol=1e-12)
    assert u["coef"] == d["coef"] and u["fitness"] == 0.5
    # centre 0 / scale 1 add no nodes
    same = unscale_inputs(d, [0.0, 0.0], [1.0, 1.0])
    assert same["nodes"] == d["nodes"]


def _fit(**kw):
    rng = np.random.default_rng(1)
    X = np.column_stack([rng.uniform(-np.pi, np.pi, 120), rng.uniform(-30, 30, 120)])
    y = -np.abs(X[:, 0]) - 0.01 * X[:, 1] ** 2
    cfg = SNGPConfig(**{"population_size": 150, "tail_functions": TAIL, "head_functions": HEAD,
                        "log_interval_s": None, "version": "v2", "threads": 1, "generations": 200, **kw})
    f = LSFitter()
    return SNGPRegressor(cfg).fit(FitData({"current": X}, {"target": y}), f, seed=3), X, y


def test_scaled_fit_is_exact_in_raw_variables_and_seeded():
    res, X, y = _fit(input_scale="extent")
    # the model, in raw variables, reproduces the fitness the evolution saw on the scaled data
    mse = float(np.mean((res.model.value(X) - y) ** 2))
    assert mse == pytest.approx(res.fitness, rel=1e-9)
    assert res.state["input_inv_scale"] == pytest.approx([1 / np.pi, 1 / 30], rel=0.05)
    # without the rewrite the same graph on raw states is a different function
    from esrl.regressors.sngp.graph import graph_of, evaluate_graph
    d = res.info["model"]
    F = evaluate_graph(graph_of(d), X)
    assert np.allclose(d["coef"][0] + F @ np.asarray(d["coef"][1:]), res.model.value(X), atol=1e-9)
    again, _, _ = _fit(input_scale="extent")
    assert again.fitness == res.fitness and again.info["model"] == res.info["model"]
    raw, _, _ = _fit()
    assert raw.fitness != res.fitness  # a different search space


def test_input_scale_config_validation():
    with pytest.raises(ConfigError, match="input_scale = 'minmax' is invalid"):
        SNGPConfig(input_scale="minmax")
    assert SNGPConfig().input_scale is None
