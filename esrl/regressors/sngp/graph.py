"""From population nodes to models: pruned expression graphs, complexity, model construction.

Pruning (what "node count after pruning" means everywhere in SNGP):

1. every constant-valued sub-expression (head nodes, constants, and tail nodes without a variable
   below them) is folded into a single ``("const", value)`` node, its value taken from the cached
   output (so ``div(1, 2)`` becomes ``0.5``);
2. features whose coefficient is exactly 0 are dropped, and so is an intercept beta_0 == 0;
3. value-preserving rewrites (bit for bit, the primitives compute exactly these products):
   ``mul(a, a) -> square(a)``, ``mul(square(a), a)`` / ``mul(a, square(a)) -> cube(a)``,
   ``square(square(a)) -> quart(a)``, ``mul(a, 1)`` / ``mul(1, a)`` / ``add(a, 0)`` /
   ``add(0, a)`` / ``sub(a, 0) -> a``;
4. the complexity is the number of nodes of the model written as one expression *tree*
   ``beta_0 + beta_1 * p_1 + ... + beta_q * p_q``: tree size of every kept feature (a shared
   sub-expression counts once per use, as in tree GP), plus 2 per kept feature (the coefficient
   and the multiplication), plus 1 for a non-zero intercept, plus one addition per extra term.

   Example: ``-200 * square(sin(mul(x0, 0.5))) - 0.1 * square(x1)`` has 5 + 2 feature nodes,
   2 + 2 coefficient nodes and 1 addition: 12 nodes.
"""
from __future__ import annotations

from typing import Any, Sequence

import numpy as np

from esrl.models.base import VModel
from esrl.models.expression import ExpressionGraph

MODEL_FORMAT = "esrl.sngp_model/1"


def complexity(sizes: Sequence[int], coef: Sequence[float]) -> int:
    """Tree node count of ``beta_0 + sum beta_j p_j`` with tree sizes ``sizes`` of p_j (pruned)."""
    terms = 0
    n = 0
    if len(coef) and coef[0] != 0.0:
        terms += 1
        n += 1
    for s, b in zip(sizes, coef[1:]):
        if b != 0.0:
            terms += 1
            n += int(s) + 2
    if terms == 0:
        return 1  # the constant 0
    return n + terms - 1


def _rewrite(name: str, args: list[int], nodes: list[list[Any]]) -> tuple[str, list[int]] | int:
    """Exact local simplification of ``name(args)``: a node id to reuse, or a (name, args)."""
    def is_const(k, v):
        return nodes[k][0] == "const" and nodes[k][1] == v

    if name == "mul" and len(args) == 2:
        a, b = args
        if a == b:
            return _rewrite("square", [a], nodes)
        if is_const(a, 1.0):
            return b
        if is_const(b, 1.0):
            return a
        if nodes[a][0] == "square" and nodes[a][1][0] == b:
            return ("cube", [b])
        if nodes[b][0] == "square" and nodes[b][1][0] == a:
            return ("cube", [a])
    elif name == "square" and nodes[args[0]][0] == "square":
        return ("quart", [nodes[args[0]][1][0]])
    elif name == "add" and len(args) == 2:
        if is_const(args[1], 0.0):
            return args[0]
        if is_const(args[0], 0.0):
            return args[1]
    elif name == "sub" and len(args) == 2 and is_const(args[1], 0.0):
        return args[0]
    return (name, args)


def _tree_sizes(nodes: list[list[Any]]) -> list[int]:
    size: list[int] = []
    for nd in nodes:
        size.append(1 if nd[0] in ("var", "const") else 1 + sum(size[k] for k in nd[1]))
    return size


def feature_graph(pop, features: Sequence[int]) -> tuple[list[list[Any]], list[int]]:
    """The pruned DAG of the expressions rooted in ``features`` (population positions).

    Returns ``(nodes, outputs)`` in :class:`ExpressionGraph` form (lists, JSON-friendly):
    constant-valued sub-expressions folded, exact rewrites applied (module docstring), only
    reachable nodes kept, topological order.
    """
    hasvar, succ = pop.hasvar, pop.succ
    keep: set[int] = set()
    stack = list(features)
    while stack:
        j = stack.pop()
        if j in keep:
            continue
        keep.add(j)
        if hasvar[j] and j >= pop.n_vars:
            stack.extend(succ[j])
    index: dict[int, int] = {}
    nodes: list[list[Any]] = []
    consts: dict[float, int] = {}
    for j in sorted(keep):
        if j < pop.n_vars:
            index[j] = len(nodes)
            nodes.append(["var", int(j)])
        elif not hasvar[j]:
            v = pop.const_value(j)  # always finite (see population docstring)
            if v not in consts:
                consts[v] = len(nodes)
                nodes.append(["const", v])
            index[j] = consts[v]
        else:
            r = _rewrite(pop.prims[pop.func[j]].name, [index[k] for k in succ[j]], nodes)
            if isinstance(r, int):
                index[j] = r
            else:
                index[j] = len(nodes)
                nodes.append([r[0], r[1]])
    outputs = [index[j] for j in features]
    return _reachable(nodes, outputs)


def _reachable(nodes: list[list[Any]], outputs: list[int]) -> tuple[list[list[Any]], list[int]]:
    keep = set()
    stack = list(outputs)
    while stack:
        k = stack.pop()
        if k in keep:
            continue
        keep.add(k)
        if nodes[k][0] not in ("var", "const"):
            stack.extend(nodes[k][1])
    new_id: dict[int, int] = {}
    out_nodes: list[list[Any]] = []
    for k in sorted(keep):
        nd = nodes[k]
        new_id[k] = len(out_nodes)
        if nd[0] in ("var", "const"):
            out_nodes.append(list(nd))
        else:
            out_nodes.append([nd[0], [new_id[c] for c in nd[1]]])
    return out_nodes, [new_id[k] for k in outputs]


def model_dict(pop, features: Sequence[int], coef: Sequence[float], fitness: float,
               variable_names: Sequence[str] | None = None) -> dict[str, Any]:
    """A JSON-friendly description of the linear model over ``features`` (pruned, see above).

    Features with a zero coefficient are dropped here.
    """
    coef = [float(c) for c in coef]
    keep = [k for k, b in enumerate(coef[1:]) if b != 0.0]
    feats = [int(features[k]) for k in keep]
    nodes, outputs = feature_graph(pop, feats)
    kept_coef = [coef[0]] + [coef[k + 1] for k in keep]
    return make_dict(pop.n_vars, nodes, outputs, kept_coef, fitness, variable_names)


def make_dict(n_vars: int, nodes, outputs, coef, fitness: float, variable_names=None) -> dict[str, Any]:
    size = _tree_sizes(nodes)
    return {"format": MODEL_FORMAT, "n_vars": int(n_vars), "nodes": nodes, "outputs": list(outputs),
            "coef": [float(c) for c in coef], "fitness": float(fitness),
            "complexity": complexity([size[k] for k in outputs], coef),
            "variable_names": list(variable_names) if variable_names is not None else None}


def scaled_inputs(X: np.ndarray, center: np.ndarray, inv_scale: np.ndarray) -> np.ndarray:
    """(X - center) * inv_scale per column: exactly what :func:`unscale_inputs` makes a model
    compute for each variable (same operations, same rounding)."""
    return (np.asarray(X, dtype=np.float64) - center) * inv_scale


def unscale_inputs(d: dict[str, Any], center: Sequence[float], inv_scale: Sequence[float]) -> dict[str, Any]:
    """A model dict evolved on scaled variables z_i = (x_i - center_i) * inv_scale_i, rewritten
    in the original variables: every ``("var", i)`` node becomes ``mul(sub(x_i, center_i),
    inv_scale_i)`` (``sub`` omitted when center_i = 0, ``mul`` when inv_scale_i = 1), so the model
    computes the same values as the population did on the scaled data. Coefficients unchanged."""
    nodes, new_id, out = d["nodes"], {}, []
    consts: dict[float, int] = {}

    def const(v):
        v = float(v)
        if v not in consts:
            consts[v] = len(out)
            out.append(["const", v])
        return consts[v]

    for k, nd in enumerate(nodes):
        if nd[0] == "var":
            i = int(nd[1])
            out.append(["var", i])
            z = len(out) - 1
            if float(center[i]) != 0.0:
                c = const(center[i])
                out.append(["sub", [z, c]])
                z = len(out) - 1
            if float(inv_scale[i]) != 1.0:
                c = const(inv_scale[i])
                out.append(["mul", [z, c]])
                z = len(out) - 1
            new_id[k] = z
        elif nd[0] == "const":
            new_id[k] = const(nd[1])
        else:
            out.append([nd[0], [new_id[c] for c in nd[1]]])
            new_id[k] = len(out) - 1
    outputs = [new_id[k] for k in d["outputs"]]
    return make_dict(d["n_vars"], out, outputs, d["coef"], d.get("fitness", float("nan")),
                     d.get("variable_names"))


def strip_constant_factors(d: dict[str, Any]) -> dict[str, Any]:
    """Features with their constant root factors/offsets removed (coefficients not refitted).

    ``mul(c, g)`` / ``mul(g, c)`` -> ``g`` and ``add(g, c)`` / ``add(c, g)`` / ``sub(g, c)`` -> ``g``,
    ``sub(c, g)`` -> ``g`` at the root of a feature, and ``square|cube|quart(mul(c, g))`` ->
    ``square|cube|quart(g)``: in a linear model the coefficients and the intercept absorb them,
    so a refit gives the same fit (up to rounding) with fewer nodes. The caller refits.
    """
    nodes = [list(nd) for nd in d["nodes"]]

    def const(k):
        return nodes[k][0] == "const"

    def strip(k):
        for _ in range(64):
            nd = nodes[k]
            if nd[0] in ("mul", "add", "sub") and len(nd[1]) == 2:
                a, b = nd[1]
                if const(a) and not const(b):
                    k = b
                    continue
                if const(b) and not const(a):
                    k = a
                    continue
            if nd[0] in ("square", "cube", "quart"):
                c = nodes[nd[1][0]]
                if c[0] == "mul" and (const(c[1][0]) != const(c[1][1])):
                    inner = c[1][1] if const(c[1][0]) else c[1][0]
                    nodes.append([nd[0], [inner]])
                    k = len(nodes) - 1
                    continue
            return k
        return k

    outputs = [strip(k) for k in d["outputs"]]
    # appended nodes refer to lower ids only, so re-sorting by id keeps a topological order
    nodes2, outputs2 = _reachable_any(nodes, outputs)
    return make_dict(d["n_vars"], nodes2, outputs2, d["coef"], d.get("fitness", float("nan")),
                     d.get("variable_names"))


def merge_constant_factors(d: dict[str, Any]) -> dict[str, Any]:
    """``mul(c1, mul(c2, g)) -> mul(c1 * c2, g)`` (any argument order), applied bottom-up, so a
    chain of constant factors becomes one constant. Equal up to rounding; the caller refits."""
    nodes = [list(nd) for nd in d["nodes"]]

    def split(k):
        nd = nodes[k]
        if nd[0] == "mul" and len(nd[1]) == 2:
            a, b = nd[1]
            ca, cb = nodes[a][0] == "const", nodes[b][0] == "const"
            if ca and not cb:
                return a, b
            if cb and not ca:
                return b, a
        return None

    n0 = len(nodes)
    for k in range(n0):
        s1 = split(k)
        if s1 is None:
            continue
        s2 = split(s1[1])
        if s2 is None:
            continue
        nodes.append(["const", float(nodes[s1[0]][1]) * float(nodes[s2[0]][1])])
        nodes[k] = ["mul", [len(nodes) - 1, s2[1]]]
    if len(nodes) == n0:
        return d
    nodes2, outputs2 = _reachable_any(nodes, list(d["outputs"]))
    return make_dict(d["n_vars"], nodes2, outputs2, d["coef"], d.get("fitness", float("nan")),
                     d.get("variable_names"))


def _reachable_any(nodes, outputs):
    # like _reachable, but for node lists where appended nodes may sit after their users' ids:
    # order by dependency (DFS post-order) instead of by id
    order: list[int] = []
    seen: set[int] = set()

    def visit(k):
        if k in seen:
            return
        seen.add(k)
        if nodes[k][0] not in ("var", "const"):
            for c in nodes[k][1]:
                visit(c)
        order.append(k)

    for o in outputs:
        visit(o)
    new_id = {}
    out = []
    for k in order:
        nd = nodes[k]
        new_id[k] = len(out)
        out.append(list(nd) if nd[0] in ("var", "const") else [nd[0], [new_id[c] for c in nd[1]]])
    return out, [new_id[o] for o in outputs]


def graph_of(d: dict[str, Any]) -> ExpressionGraph:
    nodes = []
    for nd in d["nodes"]:
        if nd[0] == "var":
            nodes.append(("var", int(nd[1])))
        elif nd[0] == "const":
            nodes.append(("const", float(nd[1])))
        else:
            nodes.append((str(nd[0]), tuple(int(k) for k in nd[1])))
    return ExpressionGraph(tuple(nodes), tuple(int(k) for k in d["outputs"]), int(d["n_vars"]))


def build_model(d: dict[str, Any]):
    """The V model of a model dict: ``esrl.models.symbolic.SymbolicV`` when available.

    The import is lazy so that this package does not depend on when that module lands; without
    it a small :class:`GraphModel` with the same value/expr interface is returned.
    """
    graph = graph_of(d)
    coef = np.asarray(d["coef"], dtype=np.float64)
    names = d.get("variable_names")
    try:
        from esrl.models.symbolic import SymbolicV
    except ImportError:
        return GraphModel(graph, coef, names)
    info = {"fitness": float(d.get("fitness", float("nan"))), "complexity": int(d.get("complexity", 0)),
            "regressor": "sngp"}
    return SymbolicV(graph, coef, variable_names=names, info=info)


def evaluate_graph(graph: ExpressionGraph, X: np.ndarray) -> np.ndarray:
    """(B, q) feature values of ``graph.outputs`` at states ``X`` (B, n)."""
    from esrl.models.functions import get

    X = np.asarray(X, dtype=np.float64)
    vals: list[Any] = []
    with np.errstate(all="ignore"):
        for nd in graph.nodes:
            if nd[0] == "var":
                vals.append(X[:, nd[1]])
            elif nd[0] == "const":
                vals.append(np.full(X.shape[0], nd[1]))
            else:
                vals.append(np.asarray(get(nd[0]).numpy(*[vals[k] for k in nd[1]]), dtype=np.float64))
    if not graph.outputs:
        return np.zeros((X.shape[0], 0))
    return np.stack([vals[k] for k in graph.outputs], axis=1)


def sympy_of(graph: ExpressionGraph, coef: np.ndarray, variable_names=None):
    import sympy as sp

    from esrl.models.functions import get

    names = variable_names or [f"x{i}" for i in range(graph.n_vars)]
    syms = [sp.Symbol(n) for n in names]
    ex: list[Any] = []
    for nd in graph.nodes:
        if nd[0] == "var":
            ex.append(syms[nd[1]])
        elif nd[0] == "const":
            ex.append(sp.Float(nd[1]))
        else:
            ex.append(get(nd[0]).sympy(*[ex[k] for k in nd[1]]))
    total = sp.Float(coef[0]) if coef[0] != 0 else sp.Integer(0)
    for b, k in zip(coef[1:], graph.outputs):
        total = total + sp.Float(b) * ex[k]
    return total


class GraphModel(VModel):
    """Fallback linear-in-parameters symbolic model (used only if SymbolicV is unavailable)."""

    capabilities = frozenset({"value", "symbolic"})

    def __init__(self, graph: ExpressionGraph, coef: np.ndarray, variable_names=None):
        self.graph = graph
        self.coef = np.asarray(coef, dtype=np.float64)
        self.variable_names = variable_names

    def value(self, x: np.ndarray) -> np.ndarray:
        x = np.atleast_2d(np.asarray(x, dtype=np.float64))
        return self.coef[0] + evaluate_graph(self.graph, x) @ self.coef[1:]

    def expr(self):
        return sympy_of(self.graph, self.coef, self.variable_names)
