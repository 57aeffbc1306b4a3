"""Symbolic V model: a linear combination of expression features, thesis (4.7).

``V(x) = coef[0] + sum_j coef[j+1] p_j(x)`` where ``p_1..p_q`` are the outputs of an
:class:`~esrl.models.expression.ExpressionGraph` (the SNGP features). The model is a
:class:`~esrl.models.base.VModel` with capabilities ``{"value", "grad", "symbolic"}``.

Evaluation
    ``value`` and ``grad`` are compiled once, lazily, with ``sympy.lambdify(..., cse=True)``
    from the sympy form of V and of its gradient list (sympy differentiates; common
    sub-expressions are computed once per call). Both always return full arrays -- (B,) and
    (B, n) -- even where an entry is a constant. :meth:`value_and_grad` returns both from one
    compiled function (V and the gradient share their sub-expressions: the derivers' objective
    evaluations use it). Floating-point warnings are suppressed. The
    sympy forms of the protected primitives (Piecewise, Max/Min, Abs) differentiate into
    Piecewise/Heaviside/sign terms, so the gradient is the one-sided / almost-everywhere
    derivative at a kink (e.g. ``sqrt(|a|)`` has a nan gradient at ``a = 0`` exactly).
    :meth:`features` evaluates the graph itself (the primitives' numpy forms).

Display
    :meth:`simplified` runs ``sympy.simplify`` only on small expressions (at most
    ``max_ops`` operations, :data:`SIMPLIFY_MAX_OPS` by default): simplify has no time limit
    and can take minutes on a large SNGP model, so a larger expression is returned unchanged
    (constants optionally rounded) -- it never blocks. :meth:`latex` prints the (optionally
    simplified) expression with constants rounded to ``digits`` significant digits.

Export
    :meth:`to_python_source` returns the text of a standalone Python module that defines
    ``value(x)`` and ``grad(x)`` using only numpy (no esrl import). esrl never executes it.

Persistence
    :meth:`save` / :meth:`load` write and read ``model.json`` (pure data; see
    :mod:`esrl.models.serialization`).
"""
from __future__ import annotations

import keyword
import math
import textwrap
from pathlib import Path
from typing import Any, Sequence

import numpy as np
import sympy as sp
from sympy.printing.numpy import NumPyPrinter

from esrl.models.base import VModel
from esrl.models.expression import ExpressionGraph, complexity, evaluate, prune, to_sympy

#: simplify() is attempted only on expressions with at most this many operations
SIMPLIFY_MAX_OPS = 50


class _Printer(NumPyPrinter):
    """NumPy code printer: exact (round-trip) floats; Max/Min as nested numpy.maximum/minimum
    (no functools), so generated code needs numpy only."""

    def _print_Float(self, expr):
        f = float(expr)
        if math.isfinite(f):
            return repr(f)
        if math.isnan(f):
            return self._module_format("numpy.nan")
        return ("" if f > 0 else "-") + self._module_format("numpy.inf")

    def _nested(self, fn: str, args) -> str:
        args = list(args)
        out = self._print(args[0])
        for a in args[1:]:
            out = f"{self._module_format(fn)}({out}, {self._print(a)})"
        return out

    def _print_Max(self, expr):
        return self._nested("numpy.maximum", expr.args)

    def _print_Min(self, expr):
        return self._nested("numpy.minimum", expr.args)


def _lambdify_printer() -> _Printer:
    # the settings sympy.lambdify uses for its own printer
    return _Printer({"fully_qualified_modules": False, "inline": True,
                     "allow_unknown_functions": True, "user_functions": {}})


def default_variable_names(n: int) -> list[str]:
    return [f"x{i + 1}" for i in range(n)]


def check_variable_names(names: Sequence[str], n: int, where: str = "variable_names") -> list[str]:
    names = list(names)
    if len(names) != n:
        raise ValueError(f"{where}: {len(names)} names given for {n} state variables")
    for i, s in enumerate(names):
        if not isinstance(s, str) or not s.isidentifier() or len(s) > 128:
            raise ValueError(f"{where}[{i}] = {s!r:.80}: a variable name must be an identifier "
                             f"of at most 128 characters")
    if len(set(names)) != len(names):
        raise ValueError(f"{where}: names must be unique, got {names}")
    return names


class SymbolicV(VModel):
    """V(x) = coef[0] + sum_j coef[j+1] p_j(x), p_j the outputs of ``graph``.

    ``graph`` is pruned (unreachable nodes dropped); ``coef`` has ``q + 1`` finite entries
    (bias first); ``variable_names`` (default ``x1..xn``) name the state variables in sympy,
    LaTeX and exported code; ``actions`` (M, m) is the discrete action set the model was
    learned on; ``info`` JSON-safe metadata (fitness, seed, ...).
    """

    capabilities = frozenset({"value", "grad", "symbolic"})
    #: file name the run pipeline saves this model under
    default_filename = "model.json"

    def __init__(self, graph: ExpressionGraph, coef, variable_names: Sequence[str] | None = None, *,
                 actions=None, info: dict | None = None):
        if not isinstance(graph, ExpressionGraph):
            raise TypeError(f"graph must be an ExpressionGraph, got {type(graph).__name__}")
        if graph.n_vars < 1:
            raise ValueError("a V model needs at least one state variable (graph.n_vars >= 1)")
        self.graph = prune(graph)
        coef = np.array(coef, dtype=np.float64).reshape(-1)
        q = len(self.graph.outputs)
        if coef.size != q + 1:
            raise ValueError(f"coef has {coef.size} entries; the model has {q} features + bias = {q + 1}")
        if not np.all(np.isfinite(coef)):
            raise ValueError(f"coef must be finite, got {coef.tolist()}")
        coef.setflags(write=False)
        self.coef = coef
        n = self.graph.n_vars
        self.variable_names = check_variable_names(
            default_variable_names(n) if variable_names is None else variable_names, n)
        if actions is not None:
            actions = np.atleast_2d(np.asarray(actions, dtype=np.float64))
            if actions.ndim != 2:
                raise ValueError(f"actions must be (M, m), got shape {actions.shape}")
        self.actions = actions
        self.info = dict(info or {})
        self._cache: dict[str, Any] = {}

    # --- basic properties -------------------------------------------------------------------------
    @property
    def n_vars(self) -> int:
        return self.graph.n_vars

    @property
    def n_features(self) -> int:
        return len(self.graph.outputs)

    @property
    def complexity(self) -> int:
        """Number of graph nodes (after pruning; shared sub-expressions count once)."""
        return complexity(self.graph)

    @property
    def symbols(self) -> list[sp.Symbol]:
        """Real sympy symbols named by ``variable_names``."""
        if "symbols" not in self._cache:
            self._cache["symbols"] = [sp.Symbol(s, real=True) for s in self.variable_names]
        return self._cache["symbols"]

    @property
    def features_expr(self) -> list[sp.Expr]:
        """The features p_1..p_q as sympy expressions of :attr:`symbols`."""
        if "features_expr" not in self._cache:
            self._cache["features_expr"] = to_sympy(self.graph, self.symbols)
        return self._cache["features_expr"]

    @property
    def expr(self) -> sp.Expr:
        """V as a sympy expression (constants are exact doubles, sympy.Float)."""
        if "expr" not in self._cache:
            terms = [sp.Float(float(c)) * p for c, p in zip(self.coef[1:], self.features_expr)]
            self._cache["expr"] = sp.Add(sp.Float(float(self.coef[0])), *terms)
        return self._cache["expr"]

    # --- numerics ---------------------------------------------------------------------------------
    def _safe(self):
        """(argument symbols _x0.._x{n-1}, V and grad in them): names that cannot clash with
        numpy functions, keywords or the generated code's own names."""
        if "safe" not in self._cache:
            args = [sp.Symbol(f"_x{i}", real=True) for i in range(self.n_vars)]
            v = self.expr.xreplace(dict(zip(self.symbols, args)))
            self._cache["safe"] = (args, v)
        return self._cache["safe"]

    def _grad_exprs(self) -> list[sp.Expr]:
        if "grad_exprs" not in self._cache:
            args, v = self._safe()
            self._cache["grad_exprs"] = [sp.diff(v, a) for a in args]
        return self._cache["grad_exprs"]

    def _compiled(self, which: str):
        """The compiled ``"value"``, ``"grad"`` or ``"value_grad"`` (V and its gradient list from
        one function, common sub-expressions of both computed once)."""
        key = "fn_" + which
        if key not in self._cache:
            args, v = self._safe()
            target = {"value": v, "grad": self._grad_exprs(), "value_grad": [v, *self._grad_exprs()]}[which]
            self._cache[key] = sp.lambdify(args, target, modules="numpy", cse=True,
                                           printer=_lambdify_printer(), dummify=False)
        return self._cache[key]

    def _states(self, x):
        x = np.asarray(x, dtype=np.float64)
        single = x.ndim == 1
        if x.shape[-1:] != (self.n_vars,) or x.ndim > 2:
            raise ValueError(f"expected states of shape (B, {self.n_vars}) or ({self.n_vars},), got {x.shape}")
        return x.reshape(-1, self.n_vars), single

    def _run(self, which: str, X: np.ndarray):
        """The compiled ``which`` (see :meth:`_compiled`) on the columns of X (B, n)."""
        fn = self._compiled(which)
        with np.errstate(all="ignore"):
            return fn(*[X[:, i] for i in range(self.n_vars)])

    def _gradient_matrix(self, cols, B: int) -> np.ndarray:
        """(B, n) from the compiled gradient entries (constant entries broadcast)."""
        G = np.empty((B, self.n_vars), dtype=np.float64)
        for i, g in enumerate(cols):
            G[:, i] = np.asarray(g, dtype=np.float64)
        return G

    def value(self, x: np.ndarray) -> np.ndarray:
        """V at states (B, n) -> (B,); a single state (n,) -> a 0-d value."""
        X, single = self._states(x)
        out = np.array(np.broadcast_to(np.asarray(self._run("value", X), dtype=np.float64), (X.shape[0],)))
        return out[0] if single else out

    def grad(self, x: np.ndarray) -> np.ndarray:
        """dV/dx at states (B, n) -> (B, n); a single state (n,) -> (n,)."""
        X, single = self._states(x)
        G = self._gradient_matrix(self._run("grad", X), X.shape[0])
        return G[0] if single else G

    def value_and_grad(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(V (B,), dV/dx (B, n)) at states (B, n) from one compiled function: the sub-expressions
        shared by V and its gradient are computed once (cheaper than :meth:`value` plus
        :meth:`grad`; equal to them up to rounding, as the shared terms may be summed in another
        order). A single state (n,) gives (0-d, (n,))."""
        X, single = self._states(x)
        B = X.shape[0]
        out = self._run("value_grad", X)
        v = np.array(np.broadcast_to(np.asarray(out[0], dtype=np.float64), (B,)))
        G = self._gradient_matrix(out[1:], B)
        return (v[0], G[0]) if single else (v, G)

    def features(self, x: np.ndarray) -> np.ndarray:
        """Feature values p_j(x), (B, q), evaluated on the graph with the primitives' numpy forms."""
        X, _ = self._states(x)
        return evaluate(self.graph, X)

    # --- display ----------------------------------------------------------------------------------
    @staticmethod
    def round_floats(expr: sp.Expr, digits: int) -> sp.Expr:
        """``expr`` with every Float rounded to ``digits`` significant digits (display only)."""
        return expr.xreplace({f: sp.Float(f, digits) for f in expr.atoms(sp.Float)})

    def simplified(self, *, max_ops: int = SIMPLIFY_MAX_OPS, digits: int | None = None) -> sp.Expr:
        """V simplified for display.

        ``sympy.simplify`` is attempted only if V has at most ``max_ops`` operations
        (``sympy.count_ops``); otherwise, or if simplify fails, V is returned as is. This bounds
        the time: simplify has no timeout of its own. ``digits`` rounds the constants of the
        result. The result is for reading only -- evaluation always uses :attr:`expr`.
        """
        e = self.expr
        if sp.count_ops(e) <= max_ops:
            try:
                e = sp.simplify(e)
            except Exception:  # display helper: never fail, fall back to the plain form
                e = self.expr
        return self.round_floats(e, digits) if digits else e

    def latex(self, digits: int | None = 4, simplify: bool = False) -> str:
        """LaTeX of V (constants rounded to ``digits`` significant digits; None keeps all)."""
        e = self.simplified(digits=None) if simplify else self.expr
        if digits:
            e = self.round_floats(e, digits)
        return sp.latex(e)

    def __str__(self) -> str:
        return f"V({', '.join(self.variable_names)}) = {self.round_floats(self.expr, 6)}"

    def __repr__(self) -> str:
        return (f"SymbolicV(n_vars={self.n_vars}, features={self.n_features}, "
                f"complexity={self.complexity})")

    # --- export -----------------------------------------------------------------------------------
    def to_python_source(self, func_name: str = "value") -> str:
        """Text of a standalone Python module (numpy only, no esrl) defining ``func_name(x)``
        -> V and a gradient function ``grad(x)`` (``<func_name>_grad`` if func_name is not
        "value"). Both accept (B, n) or (n,) like :meth:`value` / :meth:`grad`."""
        if not func_name.isidentifier() or keyword.iskeyword(func_name) or func_name.startswith("_"):
            raise ValueError(f"func_name = {func_name!r} is not a valid public Python function name")
        grad_name = "grad" if func_name == "value" else f"{func_name}_grad"
        if func_name in ("numpy", "math", "N_VARS", "VARIABLES"):
            raise ValueError(f"func_name = {func_name!r} clashes with a module-level name")
        args, v = self._safe()
        printer = _Printer()  # fully qualified: numpy.sin, ...
        n = self.n_vars

        def body(exprs: list[sp.Expr]) -> tuple[list[str], list[str]]:
            repl, red = sp.cse(exprs, symbols=sp.numbered_symbols("_t"), list=True)
            lines = [f"{printer.doprint(s)} = {printer.doprint(e)}" for s, e in repl]
            return lines, [printer.doprint(e) for e in red]

        v_lines, (v_out,) = body([v])
        g_lines, g_outs = body(self._grad_exprs())
        modules = set(printer.module_imports)
        if not modules <= {"numpy", "math"}:
            raise ValueError(f"cannot export: the expression needs modules {sorted(modules)}")

        def indent(lines: list[str], k: int) -> str:
            return "".join(" " * k + s + "\n" for s in lines)

        unpack = [f"_x{i} = x[:, {i}]" for i in range(n)]
        shown = textwrap.wrap(f"V({', '.join(self.variable_names)}) = {self.round_floats(self.expr, 6)}",
                              width=96, break_long_words=True, break_on_hyphens=False)
        if len(shown) > 40:
            shown = shown[:40] + ["..."]
        header = [
            "# Value function exported by esrl (SymbolicV.to_python_source). Generated code.",
            "# Requires numpy only.",
            "#",
            *[f"# {s}" for s in shown],
            "#",
            *[f"# x[:, {i}] = {s}" for i, s in enumerate(self.variable_names)],
        ]
        check = (
            "    x = numpy.asarray(x, dtype=numpy.float64)\n"
            "    single = x.ndim == 1\n"
            "    if x.shape[-1:] != (N_VARS,) or x.ndim > 2:\n"
            "        raise ValueError(f\"expected states of shape (B, {N_VARS}) or ({N_VARS},), got {x.shape}\")\n"
            "    x = x.reshape(-1, N_VARS)\n"
            "    n = x.shape[0]\n"
        )
        grad_assign = [f"g[:, {i}] = {e}" for i, e in enumerate(g_outs)]
        src = (
            "\n".join(header) + "\n"
            + "".join(f"import {m}\n" for m in sorted(modules | {"numpy"}))
            + "\n"
            + f"N_VARS = {n}\n"
            + f"VARIABLES = {tuple(self.variable_names)!r}\n"
            + "\n\n"
            + f"def {func_name}(x):\n"
            + "    \"\"\"V at states x: (B, N_VARS) -> (B,), or (N_VARS,) -> float.\"\"\"\n"
            + check
            + indent(unpack, 4)
            + "    with numpy.errstate(all=\"ignore\"):\n"
            + indent(v_lines, 8)
            + f"        v = {v_out}\n"
            + "    v = numpy.array(numpy.broadcast_to(numpy.asarray(v, dtype=numpy.float64), (n,)))\n"
            + "    return float(v[0]) if single else v\n"
            + "\n\n"
            + f"def {grad_name}(x):\n"
            + "    \"\"\"dV/dx at states x: (B, N_VARS) -> (B, N_VARS), or (N_VARS,) -> (N_VARS,).\"\"\"\n"
            + check
            + indent(unpack, 4)
            + "    g = numpy.empty((n, N_VARS), dtype=numpy.float64)\n"
            + "    with numpy.errstate(all=\"ignore\"):\n"
            + indent(g_lines, 8)
            + indent(grad_assign, 8)
            + "    return g[0] if single else g\n"
        )
        return src

    # --- persistence ------------------------------------------------------------------------------
    def to_dict(self) -> dict[str, Any]:
        from esrl.models.serialization import symbolic_v_to_dict

        return symbolic_v_to_dict(self)

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> "SymbolicV":
        from esrl.models.serialization import symbolic_v_from_dict

        return symbolic_v_from_dict(d)

    def save(self, path: str | Path) -> Path:
        """Write ``model.json`` (data only) to ``path``, atomically."""
        from esrl.models.serialization import save_symbolic_v

        return save_symbolic_v(self, path)

    @classmethod
    def load(cls, path: str | Path) -> "SymbolicV":
        """Read a ``model.json``; never executes anything from the file (ValueError if invalid)."""
        from esrl.models.serialization import load_symbolic_v

        return load_symbolic_v(path)

    # compiled functions are not picklable: drop them (they are rebuilt lazily)
    def __getstate__(self) -> dict[str, Any]:
        state = dict(self.__dict__)
        state["_cache"] = {}
        return state
