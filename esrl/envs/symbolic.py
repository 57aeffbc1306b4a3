"""The sympy model of an env and batched numpy functions compiled from it.

``SymbolicModel(env)`` (also ``env.symbolic``) holds

* symbols ``x`` (n), ``u`` (m), ``xn`` (n: the next state), as sympy column Matrices of real
  symbols ``x0..``, ``u0..``, ``xn0..`` (``state_symbols`` etc. map the env's names to them);
* ``xdot``: the continuous dynamics F(x, u) (``env.symbolic_dynamics``) and its Jacobians
  ``jac_x``, ``jac_u``;
* ``euler_step`` and ``rk4_step``: sympy Matrices of one sampling period dt (``substeps`` steps
  of dt/substeps), built by substituting stage expressions into F, so the expression is a
  shared DAG and stays tractable for the 12-D drone (built on first access);
* ``reward_expr``: rho(x, u, x') from the env's reward.

and compiled batched numpy functions, each built once with ``sympy.lambdify(..., cse=True)``:
``dynamics``, ``step`` (raw step: no angle wrapping, no ``post_step``), ``step_with_jacobians``
(exact Jacobians by the chain rule through the RK4 / Euler stages, using the compiled Jacobian
of F), ``reward`` and ``reward_gradients``. Constant entries are broadcast to the batch.
"""
from __future__ import annotations

from functools import cached_property
from typing import Any, Sequence

import numpy as np
import sympy
from sympy.printing.numpy import NumPyPrinter

from esrl.envs.rk_jacobians import integrate_with_jacobians


class wrap_angle(sympy.Function):
    """Angle wrapped into [-pi, pi): ((a + pi) mod 2 pi) - pi, with derivative 1.

    The derivative is 1 everywhere except at the jump (a = pi + 2 k pi), where it is taken as 1,
    like the numeric reward's short-way-round difference.
    """

    nargs = 1

    @classmethod
    def eval(cls, a):
        if a.is_Number:
            return sympy.Float((float(a) + np.pi) % (2.0 * np.pi) - np.pi)
        return None

    def fdiff(self, argindex: int = 1):
        return sympy.S.One

    def _eval_is_real(self):
        return self.args[0].is_real

    def _eval_evalf(self, prec):
        a = self.args[0].evalf(prec)
        if a.is_Number:
            return sympy.Float((float(a) + np.pi) % (2.0 * np.pi) - np.pi, prec)
        return None

    def _numpycode(self, printer):
        a = printer._print(self.args[0])
        pi = printer._module_format("numpy.pi")
        mod = printer._module_format("numpy.mod")
        return f"({mod}({a} + {pi}, 2*{pi}) - {pi})"



class Batched:
    """A list of sympy expressions compiled once into a batched numpy function.

    ``f(*cols)`` takes one (B,) array per argument symbol and returns (B, *shape) float64.
    Identically-zero entries are not compiled; constant entries are broadcast to B.
    """

    def __init__(self, exprs: Sequence[Any], args: Sequence[sympy.Symbol], shape: tuple[int, ...]):
        exprs = [sympy.sympify(e) for e in exprs]
        self.shape = tuple(shape)
        self.size = len(exprs)
        assert self.size == int(np.prod(self.shape, dtype=int)), (self.size, self.shape)
        self.nonzero = [i for i, e in enumerate(exprs) if not (e.is_Number and e == 0)]
        keep = [exprs[i] for i in self.nonzero]
        self._f = sympy.lambdify(list(args), keep, modules="numpy", cse=True) if keep else None

    def __call__(self, *cols: np.ndarray) -> np.ndarray:
        B = len(cols[0]) if len(cols) else 1
        out = np.zeros((self.size, B))
        if self._f is not None:
            vals = self._f(*cols)
            for i, v in zip(self.nonzero, vals):
                out[i] = v  # broadcasts constants (lambdify returns plain numbers for them)
        return np.ascontiguousarray(out.T).reshape((B,) + self.shape)


class _ExactPrinter(NumPyPrinter):
    """NumPy code printer with round-trip floats (``repr``), fully qualified ``numpy.`` names."""

    def _print_Float(self, expr):
        f = float(expr)
        if np.isfinite(f):
            return repr(f)
        return "numpy.nan" if np.isnan(f) else ("" if f > 0 else "-") + "numpy.inf"


def compile_stacked(args: Sequence[sympy.Symbol], exprs: Sequence[Any], printer: type | None = None):
    """``f(*cols) -> (len(exprs), B)`` float64: the expressions compiled into one numpy function
    whose outputs are computed as *one* matrix product.

    The common subexpressions are computed first (``sympy.cse``); every (reduced) output is then a
    linear combination c_0 + sum_t c_t T_t of non-constant terms T_t (``as_coefficients_dict``),
    so the outputs are ``C @ stack(T) + c_0`` with the coefficient matrix C built here: one
    stacking and one matrix product instead of two numpy calls per term. When a term is not
    finite, each output is summed from its own terms instead (so an inf term gives nan only
    where it occurs, as with ``lambdify``, not through 0 * inf in the product). Equal to ``lambdify``
    of the same expressions up to rounding (the sums are taken in another order; floats are
    printed exactly; ``printer``: a NumPyPrinter subclass to print with, default round-trip floats).
    Each column argument is a (B,) array; the generated source is built here
    from the given expressions only (no user text is executed).
    """
    exprs = [sympy.sympify(e) for e in exprs]
    args = list(args)
    names = {str(a) for a in args}
    if any(not str(a).isidentifier() for a in args) or len(names) != len(args):
        raise ValueError(f"compile_stacked: argument symbols must have distinct identifier names, got {args}")
    prefix = "_t"
    while any(n.startswith(prefix) for n in names):
        prefix = "_" + prefix
    subs, red = sympy.cse(exprs, symbols=sympy.numbered_symbols(prefix))
    terms: list[Any] = []
    index: dict[Any, int] = {}
    rows = []
    for e in red:
        row = {}
        for t, c in e.as_coefficients_dict().items():
            if t == 1:
                row[None] = row.get(None, 0.0) + float(c)
                continue
            if t not in index:
                index[t] = len(terms)
                terms.append(t)
            row[index[t]] = row.get(index[t], 0.0) + float(c)
        rows.append(row)
    C = np.zeros((len(exprs), len(terms)))
    c0 = np.zeros((len(exprs), 1))
    for i, row in enumerate(rows):
        for j, c in row.items():
            if j is None:
                c0[i, 0] = c
            else:
                C[i, j] = c
    pr = (printer or _ExactPrinter)({"fully_qualified_modules": True, "inline": True, "allow_unknown_functions": True,
                        "user_functions": {}})
    argnames = [str(a) for a in args]
    lines = [f"def _stacked({', '.join(argnames)}):"]
    for sym, e in subs:
        lines.append(f"    {sym} = {pr.doprint(e)}")
    if terms:
        # a non-finite term must not reach the outputs that do not contain it (0 * inf = nan in the
        # product): then each output is summed from its own terms only
        lines.append(f"    _T = numpy.array([{', '.join(pr.doprint(t) for t in terms)}])")
        lines.append("    if _isfinite(_T).all():")
        lines.append("        return _C @ _T + _c0")
        lines.append("    return _own_terms(_T)")
    else:
        lines.append(f"    return numpy.repeat(_c0, len({argnames[0]}), axis=1)" if argnames else "    return _c0.copy()")
    src = "\n".join(lines) + "\n"
    own = [(c0[i, 0], [(j, C[i, j]) for j in np.flatnonzero(C[i])]) for i in range(len(exprs))]

    def _own_terms(T):
        out = np.empty((len(own), T.shape[1]))
        for i, (a, row) in enumerate(own):
            acc = np.full(T.shape[1], a)
            for j, c in row:
                acc += c * T[j]
            out[i] = acc
        return out

    ns = {"numpy": np, "_C": C, "_c0": c0, "_isfinite": np.isfinite, "_own_terms": _own_terms}
    exec(compile(src, "<esrl.compile_stacked>", "exec"), ns)  # noqa: S102 - source generated above
    fn = ns["_stacked"]
    fn.source = src
    return fn


def _cols(*arrays: np.ndarray) -> list[np.ndarray]:
    cols = []
    for a in arrays:
        a = np.atleast_2d(np.asarray(a, dtype=np.float64))
        cols.extend(np.ascontiguousarray(a.T))
    return cols


class SymbolicModel:
    """Sympy model of ``env`` plus compiled batched numpy functions (see module docstring)."""

    METHODS = ("rk4", "euler")

    def __init__(self, env):
        self.env = env
        n, m = env.n_states, env.n_actions
        self.n_states, self.n_actions = n, m
        self.x = sympy.Matrix(sympy.symbols(f"x0:{n}", real=True))
        self.u = sympy.Matrix(sympy.symbols(f"u0:{m}", real=True))
        self.xn = sympy.Matrix(sympy.symbols(f"xn0:{n}", real=True))
        self.state_symbols = dict(zip(env.state_names, self.x))
        self.action_symbols = dict(zip(env.action_names, self.u))
        self.next_state_symbols = dict(zip(env.state_names, self.xn))
        self.dt = float(env.dt)
        self.substeps = int(env.config.substeps)
        self.h = self.dt / self.substeps
        self.xdot = sympy.Matrix(env.symbolic_dynamics(list(self.x), list(self.u)))
        if self.xdot.shape != (n, 1):
            raise ValueError(f"{type(env).__name__}.symbolic_dynamics returned shape {self.xdot.shape}, "
                             f"expected ({n}, 1)")
        self.jac_x = self.xdot.jacobian(self.x)
        self.jac_u = self.xdot.jacobian(self.u)
        self.reward_expr = env.reward_fn.symbolic(list(self.x), list(self.u), list(self.xn))
        xu = list(self.x) + list(self.u)
        xuxn = xu + list(self.xn)
        self._F = Batched(list(self.xdot), xu, (n,))
        self._J = Batched(list(self.jac_x.row_join(self.jac_u)), xu, (n, n + m))  # row-major
        r = self.reward_expr
        grads = [sympy.diff(r, s) for s in xuxn]
        self._R = Batched([r], xuxn, (1,))
        self._RG = Batched([r] + grads, xuxn, (1 + 2 * n + m,))

    # --- sympy expressions of one sampling period ----------------------------------------------
    def _F_at(self, xs: Sequence[Any]) -> list[Any]:
        sub = dict(zip(list(self.x), xs))
        return [e.xreplace(sub) for e in self.xdot]

    @cached_property
    def euler_step(self) -> sympy.Matrix:
        """x_{k+1} for ``substeps`` explicit Euler steps of dt/substeps."""
        h = sympy.Float(self.h)
        xs = list(self.x)
        for _ in range(self.substeps):
            k = self._F_at(xs)
            xs = [a + h * b for a, b in zip(xs, k)]
        return sympy.Matrix(xs)

    @cached_property
    def rk4_step(self) -> sympy.Matrix:
        """x_{k+1} for ``substeps`` classic RK4 steps of dt/substeps (stages substituted into F)."""
        h = sympy.Float(self.h)
        h2, h6 = sympy.Float(self.h / 2), sympy.Float(self.h / 6)
        xs = list(self.x)
        for _ in range(self.substeps):
            k1 = self._F_at(xs)
            k2 = self._F_at([a + h2 * k for a, k in zip(xs, k1)])
            k3 = self._F_at([a + h2 * k for a, k in zip(xs, k2)])
            k4 = self._F_at([a + h * k for a, k in zip(xs, k3)])
            xs = [a + h6 * (p + 2 * q + 2 * r + s) for a, p, q, r, s in zip(xs, k1, k2, k3, k4)]
        return sympy.Matrix(xs)

    def step_expr(self, method: str = "rk4") -> sympy.Matrix:
        self._check_method(method)
        return self.rk4_step if method == "rk4" else self.euler_step

    # --- compiled numpy functions --------------------------------------------------------------
    def dynamics(self, X: np.ndarray, U: np.ndarray) -> np.ndarray:
        """F(X, U): (B, n), (B, m) -> (B, n)."""
        return self._F(*_cols(X, U))

    def dynamics_jacobians(self, X: np.ndarray, U: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """dF/dx (B, n, n) and dF/du (B, n, m)."""
        n = self.n_states
        J = self._J(*_cols(X, U))
        return J[:, :, :n], J[:, :, n:]

    def _check_method(self, method: str) -> None:
        if method not in self.METHODS:
            from esrl.registry import ConfigError

            raise ConfigError(f"integration method {method!r} is invalid: must be one of {', '.join(self.METHODS)}")

    def step(self, X: np.ndarray, U: np.ndarray, method: str = "rk4") -> np.ndarray:
        """Raw step over dt (``substeps`` steps): no angle wrapping, no ``post_step``."""
        self._check_method(method)
        X = np.atleast_2d(np.asarray(X, dtype=np.float64))
        U = np.atleast_2d(np.asarray(U, dtype=np.float64))
        h = self.h
        for _ in range(self.substeps):
            if method == "euler":
                X = X + h * self.dynamics(X, U)
                continue
            k1 = self.dynamics(X, U)
            k2 = self.dynamics(X + (0.5 * h) * k1, U)
            k3 = self.dynamics(X + (0.5 * h) * k2, U)
            k4 = self.dynamics(X + h * k3, U)
            X = X + (h / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
        return X

    def step_with_jacobians(self, X: np.ndarray, U: np.ndarray, method: str = "rk4"):
        """(X_next (B, n), dX_next/dX (B, n, n), dX_next/dU (B, n, m)); exact (chain rule)."""
        self._check_method(method)
        X = np.atleast_2d(np.asarray(X, dtype=np.float64))
        U = np.atleast_2d(np.asarray(U, dtype=np.float64))

        def fj(X, U):
            return (self.dynamics(X, U), *self.dynamics_jacobians(X, U))

        return integrate_with_jacobians(fj, X, U, self.h, self.substeps, method)

    def reward(self, X: np.ndarray, U: np.ndarray, Xn: np.ndarray) -> np.ndarray:
        """rho(X, U, Xn) (B,), compiled from ``reward_expr``."""
        return self._R(*_cols(X, U, Xn))[:, 0]

    def reward_gradients(self, X: np.ndarray, U: np.ndarray, Xn: np.ndarray):
        """(rho (B,), d rho/dx (B, n), d rho/du (B, m), d rho/dxn (B, n))."""
        n, m = self.n_states, self.n_actions
        G = self._RG(*_cols(X, U, Xn))
        return G[:, 0], G[:, 1:1 + n], G[:, 1 + n:1 + n + m], G[:, 1 + n + m:]

    def __repr__(self) -> str:
        return f"SymbolicModel({type(self.env).__name__}, n={self.n_states}, m={self.n_actions}, dt={self.dt})"

