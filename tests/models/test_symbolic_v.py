"""SymbolicV: value/grad vs hand formulas and finite differences, LaTeX, exported source."""
import pickle

import numpy as np
import pytest
import sympy as sp

from esrl.models import functions
from esrl.models.base import VModel
from esrl.models.expression import ExpressionGraph, evaluate
from esrl.models.symbolic import SymbolicV

RNG = np.random.default_rng(11)


def hand_model():
    """V = 0.5 + 2 sin(3 a) - 1.5 a^2 w + 0.25 w^3 + 4 (shared node s = sin(3a) used twice)."""
    nodes = [("var", 0),               # 0 a
             ("var", 1),               # 1 w
             ("const", 3.0),           # 2
             ("mul", (2, 0)),          # 3 3a
             ("sin", (3,)),            # 4 s = sin(3a)
             ("square", (0,)),         # 5 a^2
             ("mul", (5, 1)),          # 6 a^2 w
             ("cube", (1,)),           # 7 w^3
             ("const", 4.0),           # 8 constant feature
             ("add", (4, 4)),          # 9 2 s (shared)
             ("tanh", (1,))]           # 10 unused -> pruned
    g = ExpressionGraph(nodes, (4, 6, 7, 8, 9), 2)
    coef = [0.5, 1.0, -1.5, 0.25, 1.0, 0.5]  # 1.0 s + 0.5 (2 s) = 2 s
    return SymbolicV(g, coef, ["alpha", "omega"])


def hand_value(X):
    a, w = X[:, 0], X[:, 1]
    return 0.5 + 2.0 * np.sin(3 * a) - 1.5 * a ** 2 * w + 0.25 * w ** 3 + 4.0


def hand_grad(X):
    a, w = X[:, 0], X[:, 1]
    return np.stack([6.0 * np.cos(3 * a) - 3.0 * a * w, -1.5 * a ** 2 + 0.75 * w ** 2], axis=1)


def all_primitives_model():
    """Every built-in primitive, on shifted arguments away from its kinks."""
    nodes = [("var", 0), ("var", 1), ("var", 2), ("const", 0.3), ("add", (0, 3)), ("mul", (1, 2))]
    outs = []
    for name in functions.available():
        arity = functions.get(name).arity
        args = (4, 5, 1)[:arity]
        nodes.append((name, args))
        outs.append(len(nodes) - 1)
    g = ExpressionGraph(nodes, tuple(outs), 3)
    coef = np.linspace(-1.0, 1.0, len(outs) + 1)
    return SymbolicV(g, coef, ["x", "y", "z"])


def fd_grad(model, X, h=1e-6):
    G = np.empty_like(X)
    for i in range(X.shape[1]):
        e = np.zeros(X.shape[1])
        e[i] = h
        G[:, i] = (model.value(X + e) - model.value(X - e)) / (2 * h)
    return G


def test_interface_and_capabilities():
    m = hand_model()
    assert isinstance(m, VModel)
    assert m.capabilities == frozenset({"value", "grad", "symbolic"})
    assert m.default_filename == "model.json"
    assert m.n_vars == 2 and m.n_features == 5
    assert m.complexity == 10  # the tanh node is pruned
    assert len(m.graph.nodes) == 10


def test_value_and_grad_match_hand_formulas():
    m = hand_model()
    X = RNG.uniform(-2, 2, size=(300, 2))
    np.testing.assert_allclose(m.value(X), hand_value(X), rtol=1e-13, atol=1e-12)
    np.testing.assert_allclose(m.grad(X), hand_grad(X), rtol=1e-13, atol=1e-12)
    # features = the graph's numpy evaluation
    np.testing.assert_allclose(m.value(X), m.coef[0] + m.features(X) @ m.coef[1:], rtol=1e-13, atol=1e-12)
    # a single state gives a scalar / (n,)
    np.testing.assert_allclose(m.value(X[0]), hand_value(X[:1])[0])
    assert m.grad(X[0]).shape == (2,)
    assert m.value(np.zeros((0, 2))).shape == (0,)
    assert m.grad(np.zeros((0, 2))).shape == (0, 2)
    with pytest.raises(ValueError, match=r"\(B, 2\)"):
        m.value(np.zeros((3, 3)))


def test_expr_and_features_expr():
    m = hand_model()
    a, w = m.symbols
    assert [s.name for s in m.symbols] == ["alpha", "omega"]
    want = 4.5 + 2 * sp.sin(sp.Float(3.0) * a) - 1.5 * a ** 2 * w + 0.25 * w ** 3
    assert sp.simplify(m.expr - want) == 0
    assert len(m.features_expr) == 5
    assert sp.simplify(m.features_expr[1] - a ** 2 * w) == 0


def test_constant_entries_are_broadcast():
    # V = 2 + 3 x1 (gradient entries constant: 3 and 0), and V constant
    g = ExpressionGraph([("var", 0)], (0,), 2)
    m = SymbolicV(g, [2.0, 3.0])
    X = RNG.uniform(-1, 1, size=(7, 2))
    np.testing.assert_allclose(m.value(X), 2.0 + 3.0 * X[:, 0])
    G = m.grad(X)
    assert G.shape == (7, 2)
    np.testing.assert_array_equal(G, np.tile([3.0, 0.0], (7, 1)))
    c = SymbolicV(ExpressionGraph([("var", 0)], (), 2), [1.25])
    assert c.value(X).shape == (7,) and np.all(c.value(X) == 1.25)
    assert c.grad(X).shape == (7, 2) and np.all(c.grad(X) == 0.0)
    # a returned value is never a view of the input
    ident = SymbolicV(ExpressionGraph([("var", 0)], (0,), 1), [0.0, 1.0])
    Y = np.ones((3, 1))
    v = ident.value(Y)
    v[:] = 5.0
    assert np.all(Y == 1.0)


def test_all_primitives_value_matches_graph_and_grad_matches_finite_differences():
    m = all_primitives_model()
    X = RNG.uniform(-1.5, 1.5, size=(200, 3))
    want = m.coef[0] + evaluate(m.graph, X) @ m.coef[1:]
    np.testing.assert_allclose(m.value(X), want, rtol=1e-10, atol=1e-10)
    G = m.grad(X)
    assert G.shape == (200, 3) and np.all(np.isfinite(G))
    np.testing.assert_allclose(G, fd_grad(m, X), rtol=1e-5, atol=1e-5)


def test_grad_matches_finite_differences_hand_model():
    m = hand_model()
    X = RNG.uniform(-2, 2, size=(100, 2))
    np.testing.assert_allclose(m.grad(X), fd_grad(m, X), rtol=1e-6, atol=1e-6)


def test_fused_value_and_grad_equals_value_and_grad():
    """value_and_grad (one compiled function, shared sub-expressions) = value and grad up to
    rounding, on the hand model, every primitive and constant entries; shapes as value/grad."""
    for m, X in ((hand_model(), RNG.uniform(-2, 2, size=(300, 2))),
                 (all_primitives_model(), RNG.uniform(-1.5, 1.5, size=(200, 3)))):
        v, G = m.value_and_grad(X)
        assert v.shape == (len(X),) and G.shape == X.shape
        np.testing.assert_allclose(v, m.value(X), rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(G, m.grad(X), rtol=1e-12, atol=1e-12)
        v1, g1 = m.value_and_grad(X[0])
        assert np.ndim(v1) == 0 and g1.shape == (X.shape[1],)
        np.testing.assert_allclose(v1, v[0], rtol=1e-15)
    m = all_primitives_model()
    X3 = RNG.uniform(-1.5, 1.5, size=(200, 3))
    np.testing.assert_allclose(m.value_and_grad(X3)[1], fd_grad(m, X3), rtol=1e-5, atol=1e-5)
    m = hand_model()
    X = RNG.uniform(-2, 2, size=(50, 2))
    np.testing.assert_allclose(m.value_and_grad(X)[1], hand_grad(X), rtol=1e-13, atol=1e-12)
    # constant gradient entries and a constant V are broadcast to full arrays
    lin = SymbolicV(ExpressionGraph([("var", 0)], (0,), 2), [2.0, 3.0])
    v, G = lin.value_and_grad(X[:7])
    np.testing.assert_array_equal(v, 2.0 + 3.0 * X[:7, 0])
    np.testing.assert_array_equal(G, np.tile([3.0, 0.0], (7, 1)))
    c = SymbolicV(ExpressionGraph([("var", 0)], (), 2), [1.25])
    v, G = c.value_and_grad(X[:4])
    assert v.shape == (4,) and np.all(v == 1.25) and G.shape == (4, 2) and np.all(G == 0.0)
    v, G = m.value_and_grad(np.zeros((0, 2)))
    assert v.shape == (0,) and G.shape == (0, 2)
    fn = m._cache["fn_value_grad"]
    m.value_and_grad(X)
    assert m._cache["fn_value_grad"] is fn


def test_compiled_once():
    m = hand_model()
    X = RNG.uniform(-1, 1, size=(5, 2))
    m.value(X)
    m.grad(X)
    fv, fg = m._cache["fn_value"], m._cache["fn_grad"]
    m.value(X)
    m.grad(X)
    assert m._cache["fn_value"] is fv and m._cache["fn_grad"] is fg


def test_latex_and_simplified():
    m = hand_model()
    tex = m.latex()
    for s in (r"\alpha", r"\omega", r"\sin"):
        assert s in tex
    assert "4.5" in tex
    s = m.simplified(digits=3)
    a, w = m.symbols
    assert sp.simplify(m.simplified() - m.expr) == 0
    assert s.free_symbols == {a, w}
    # a large expression is returned without simplification (bounded time)
    assert m.simplified(max_ops=0) == m.expr
    assert "alpha" in str(m)


def _exec_source(src):
    ns = {}
    exec(compile(src, "<exported>", "exec"), ns)  # the test executes the code it generated
    return ns


@pytest.mark.parametrize("make", [hand_model, all_primitives_model])
def test_exported_python_source_reproduces_value_and_grad(make):
    m = make()
    src = m.to_python_source()
    code = [line for line in src.splitlines() if not line.lstrip().startswith("#")]
    assert not any("esrl" in line for line in code)  # comments may mention esrl, code may not
    assert "import numpy" in src
    for line in src.splitlines():
        if line.startswith(("import", "from")):
            assert line in ("import numpy", "import math"), line
    ns = _exec_source(src)
    X = RNG.uniform(-1.5, 1.5, size=(50, m.n_vars))
    np.testing.assert_allclose(ns["value"](X), m.value(X), rtol=1e-14, atol=1e-14)
    np.testing.assert_allclose(ns["grad"](X), m.grad(X), rtol=1e-14, atol=1e-14)
    assert isinstance(ns["value"](X[0]), float)
    assert ns["grad"](X[0]).shape == (m.n_vars,)
    assert ns["VARIABLES"] == tuple(m.variable_names)


def test_exported_source_custom_name_and_clashing_variable_names():
    # variable names that clash with numpy functions / generated names must not matter
    g = ExpressionGraph([("var", 0), ("var", 1), ("var", 2), ("sin", (0,)), ("mul", (3, 1)),
                         ("add", (4, 2))], (5,), 3)
    m = SymbolicV(g, [0.1, 2.0], ["sin", "x", "lambda_"])
    ns = _exec_source(m.to_python_source("vfun"))
    X = RNG.uniform(-1, 1, size=(9, 3))
    want = 0.1 + 2.0 * (np.sin(X[:, 0]) * X[:, 1] + X[:, 2])
    np.testing.assert_allclose(ns["vfun"](X), want, rtol=1e-14)
    np.testing.assert_allclose(m.value(X), want, rtol=1e-14)
    np.testing.assert_allclose(ns["vfun_grad"](X), m.grad(X), rtol=1e-14)
    with pytest.raises(ValueError, match="func_name"):
        m.to_python_source("not valid")


def test_constructor_checks():
    g = ExpressionGraph([("var", 0)], (0,), 1)
    with pytest.raises(ValueError, match="coef has 3 entries"):
        SymbolicV(g, [1.0, 2.0, 3.0])
    with pytest.raises(ValueError, match="finite"):
        SymbolicV(g, [1.0, np.nan])
    with pytest.raises(ValueError, match="identifier"):
        SymbolicV(g, [1.0, 2.0], ["x y"])
    with pytest.raises(ValueError, match="unique"):
        SymbolicV(ExpressionGraph([("var", 0)], (0,), 2), [1.0, 2.0], ["a", "a"])
    with pytest.raises(TypeError):
        SymbolicV("x0", [1.0])
    m = SymbolicV(g, [1.0, 2.0], actions=[[-1.0], [1.0]], info={"fitness": 0.5})
    assert m.actions.shape == (2, 1) and m.info["fitness"] == 0.5
    assert m.variable_names == ["x1"]


def test_pickle_drops_compiled_functions():
    m = hand_model()
    X = RNG.uniform(-1, 1, size=(4, 2))
    v = m.value(X)
    m2 = pickle.loads(pickle.dumps(m))
    np.testing.assert_array_equal(m2.value(X), v)


def test_value_and_grad_non_finite_gradient_stays_in_the_gradient():
    """V = 2 sqrt|x0| + x1 at x0 = 0: the gradient's x0 entry is not finite there (a kink), V and
    the x1 entry are exact (the stacked outputs must not mix a non-finite term into them)."""
    g = ExpressionGraph([("var", 0), ("var", 1), ("sqrt_abs", (0,))], (2, 1), 2)
    m = SymbolicV(g, [0.5, 2.0, 1.0])
    X = np.array([[0.0, 3.0], [4.0, -1.0]])
    v, G = m.value_and_grad(X)
    np.testing.assert_allclose(v, [3.5, 0.5 + 4.0 - 1.0], rtol=1e-15)
    np.testing.assert_array_equal(G[:, 1], [1.0, 1.0])
    assert not np.isfinite(G[0, 0])
    np.testing.assert_allclose(G[1, 0], 0.5, rtol=1e-15)  # d/dx 2 sqrt(x) = 1 / sqrt(x)
    np.testing.assert_allclose(m.value(X), v, rtol=1e-15)
