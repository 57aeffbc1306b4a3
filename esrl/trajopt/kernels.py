"""Compiled (numba) kernels of the box-iLQR solver for small systems (in practice: the pendulum).

The backward and forward passes of ``esrl.trajopt.ilqr`` are Python loops over the N steps; on
the numpy layout every step costs ~80 numpy calls (~0.2 ms whatever the batch size), so for the
2-state pendulum the solver time was almost all call overhead. Compiled here:

* ``backward_m1``: the Riccati recursion of ``ilqr._backward`` for m = 1 (closed-form box QP);
* ``forward_kernel(problem)``: the closed-loop line-search rollouts of ``ilqr._forward``, with the
  env's fused RK4 step (the sympy expression of ``problem.fused_step``) compiled into the loop;
* ``row_kernel``: sympy's lambdify functions (RK4 Jacobians, reward gradients and Hessian of
  ``Problem.derivatives``) evaluated point by point, their source rewritten by ``_scalar_source``
  so that powers are evaluated as numpy evaluates them;
* ``rollout_kernels(problem)``: ``Problem.rollout`` / ``ilqr._rollout`` / ``starts.lqr_rollouts``
  on the env's RK4 (``Env._integrate_t``) from the env's optional ``scalar_dynamics``.

Same numbers, bit for bit: every sum runs in the order numpy's ``add.reduce`` takes, every
product, division, clip and comparison is the same IEEE operation (numba compiles without
fast-math, so nothing is reassociated or fused), and NaN propagates as through ``np.maximum`` /
``np.minimum``. Every compiled function that calls the C library (sin, cos, pow, ...) or
reproduces a numpy loop is checked against its numpy version on fixed points when it is built;
if any bit differs (a numpy built with other math routines, or one that dispatches ``power``
to its own AVX-512 routine, as numpy 2.4 does on such CPUs) the numpy code is used instead.
``tests/trajopt/test_kernels.py`` compares everything with the numpy paths.

numba is a dependency of esrl (pyproject.toml); without it (or with ``solver.kernel = numpy``)
the numpy code runs. Nothing is cached on disk (``cache=False``): the kernels are compiled once
per process on first use (~6-8 CPU-s for the pendulum), so no file is written and none loaded.
The compiled source is generated in this process (from sympy's lambdify output and templates).
"""
from __future__ import annotations

import inspect
import logging
import weakref

import numpy as np

from esrl.registry import ConfigError

log = logging.getLogger(__name__)

KERNELS = ("auto", "numba", "numpy")

_NUMBA = None  # the numba module, False if it cannot be imported, None before the first try


def numba_module():
    """numba, or None if it is not installed."""
    global _NUMBA
    if _NUMBA is None:
        try:
            import numba

            _NUMBA = numba
        except ImportError:  # pragma: no cover - numba is a dependency
            _NUMBA = False
    return _NUMBA or None


def check_kernel(kernel: str, what: str = "solver.kernel") -> str:
    """``kernel`` if it is one of KERNELS, else a ConfigError naming the option ``what``."""
    if kernel not in KERNELS:
        raise ConfigError(f"{what} = {kernel!r} is invalid; valid: {', '.join(KERNELS)}")
    return kernel


def use_numba(kernel: str, what: str = "solver.kernel") -> bool:
    """Whether compiled kernels are to be used for the option ``what`` (``solver.kernel`` here, RSPD's
    ``kernel``): ``numpy`` never, ``auto`` if numba can be imported, ``numba`` always (a
    ConfigError if it is not installed)."""
    check_kernel(kernel, what)
    if kernel == "numpy":
        return False
    if numba_module() is None:
        if kernel == "numba":
            raise ConfigError(f"{what} = 'numba' needs the numba package (pip install numba); "
                              "use 'auto' or 'numpy'")
        return False
    return True


# --- backward pass (m = 1) ----------------------------------------------------------------------
_BACKWARD = None


def _backward_m1_py(F, cz, czz, R, use_mu, lo_all, hi_all, Vx0, Vxx0, k_all, K_all, Qz_all, Qzz_all):
    """``ilqr._backward`` for one action, per trajectory b (independent recursions): the
    (N, ., ., B) layout of the numpy pass, outputs written into k_all (N, 1, B), K_all
    (N, 1, n, B), Qz_all (N, nz, B), Qzz_all (N, nz, nz, B)."""
    N, n, nz, B = F.shape
    Vx = np.empty(n)
    Vxx = np.empty((n, n))
    VF = np.empty((n, nz))
    Qz = np.empty(nz)
    Qzz = np.empty((nz, nz))
    Kb = np.empty(n)
    w = np.empty(nz)
    Vxn = np.empty(n)
    QG = np.empty((nz, n))
    Vxxn = np.empty((n, n))
    for b in range(B):
        for i in range(n):
            Vx[i] = Vx0[i, b]
            for j in range(n):
                Vxx[i, j] = Vxx0[i, j, b]
        for k in range(N - 1, -1, -1):
            # Q_z = c_z + F' V_x
            for j in range(nz):
                acc = F[k, 0, j, b] * Vx[0]
                for i in range(1, n):
                    acc += F[k, i, j, b] * Vx[i]
                Qz[j] = acc + cz[k, j, b]
            # VF = V_xx F, Q_zz = c_zz + F' VF
            for i in range(n):
                for j in range(nz):
                    acc = Vxx[i, 0] * F[k, 0, j, b]
                    for l in range(1, n):
                        acc += Vxx[i, l] * F[k, l, j, b]
                    VF[i, j] = acc
            for j in range(nz):
                for j2 in range(nz):
                    acc = F[k, 0, j, b] * VF[0, j2]
                    for i in range(1, n):
                        acc += F[k, i, j, b] * VF[i, j2]
                    Qzz[j, j2] = acc + czz[k, j, j2, b]
            quu = Qzz[n, n]
            if use_mu:
                quu_r = quu + R[k, 0, n, b]
            else:
                quu_r = quu
            # h = max(Q_uu, 1e-12) as np.maximum (NaN stays NaN)
            h = quu_r if (quu_r > 1e-12 or quu_r != quu_r) else 1e-12
            kk = -Qz[n] / h
            lo = lo_all[k, 0, b]
            hi = hi_all[k, 0, b]
            if kk < lo:
                kk = lo
            if kk > hi:
                kk = hi
            free = (kk > lo) and (kk < hi)
            gain = (-1.0 if free else 0.0) / h
            for i in range(n):
                if use_mu:
                    qux_r = Qzz[n, i] + R[k, 0, i, b]
                else:
                    qux_r = Qzz[n, i]
                Kb[i] = qux_r * gain
                K_all[k, 0, i, b] = Kb[i]
            k_all[k, 0, b] = kk
            for j in range(nz):
                Qz_all[k, j, b] = Qz[j]
                for j2 in range(nz):
                    Qzz_all[k, j, j2, b] = Qzz[j, j2]
            # V_x = G'(Q_z + Q_zz e), V_xx = G' Q_zz G with G = [I; K], e = [0; k]
            for j in range(nz):
                w[j] = Qzz[j, n] * kk + Qz[j]
            for i in range(n):
                Vxn[i] = Kb[i] * w[n] + w[i]
            for j in range(nz):
                for i in range(n):
                    QG[j, i] = Qzz[j, n] * Kb[i] + Qzz[j, i]
            for i in range(n):
                for l in range(n):
                    Vxxn[i, l] = Kb[i] * QG[n, l] + QG[i, l]
            for i in range(n):
                Vx[i] = Vxn[i]
                for l in range(n):
                    Vxx[i, l] = (Vxxn[i, l] + Vxxn[l, i]) * 0.5


def backward_m1():
    """The compiled ``_backward_m1_py`` (compiled on first use)."""
    global _BACKWARD
    if _BACKWARD is None:
        nb = numba_module()
        _BACKWARD = nb.njit(cache=False)(_backward_m1_py)
    return _BACKWARD


# --- sympy's generated numpy code as scalar numba code ------------------------------------------
class _ScalarPowers:
    """AST rewrite of ``a ** b`` into numpy's own evaluation of ``array ** b``: numpy computes
    ``x ** 2`` as ``x * x``, ``x ** -1`` as ``1 / x`` and ``x ** 0.5`` as ``sqrt(x)`` (its fast
    scalar powers), every other exponent with the C library's ``pow``; numba would evaluate an
    integer power by repeated multiplication (other rounding)."""

    @staticmethod
    def constant(node):
        import ast

        if isinstance(node, ast.Constant) and isinstance(node.value, (int, float)) and not isinstance(node.value, bool):
            return float(node.value)
        if isinstance(node, ast.UnaryOp) and isinstance(node.op, (ast.USub, ast.UAdd)):
            v = _ScalarPowers.constant(node.operand)
            return None if v is None else (-v if isinstance(node.op, ast.USub) else v)
        if isinstance(node, ast.BinOp) and isinstance(node.op, (ast.Add, ast.Sub, ast.Mult, ast.Div)):
            a, b = _ScalarPowers.constant(node.left), _ScalarPowers.constant(node.right)
            if a is None or b is None or (isinstance(node.op, ast.Div) and b == 0):
                return None
            return {ast.Add: a + b, ast.Sub: a - b, ast.Mult: a * b, ast.Div: a / b if b else 0.0}[type(node.op)]
        return None


def _scalar_source(fun, name: str) -> str | None:
    """The source of ``fun`` (sympy's ``lambdify`` of a list of expressions: one function,
    assignments, ``return [...]``) as a scalar function ``name`` for numba: powers as numpy
    evaluates them (``_ScalarPowers``), the returned list a tuple. None if it has another form."""
    import ast

    try:
        tree = ast.parse(inspect.getsource(fun))
    except (OSError, TypeError, SyntaxError, IndentationError):
        return None
    if len(tree.body) != 1 or not isinstance(tree.body[0], ast.FunctionDef):
        return None
    fd = tree.body[0]
    if not fd.name.startswith("_lambdifygenerated") or not fd.body or not isinstance(fd.body[-1], ast.Return):
        return None
    ret = fd.body[-1]
    if not isinstance(ret.value, ast.List) or not ret.value.elts:
        return None
    if not all(isinstance(st, ast.Assign) for st in fd.body[:-1]):
        return None

    class T(ast.NodeTransformer):
        def visit_BinOp(self, node):
            self.generic_visit(node)
            if not isinstance(node.op, ast.Pow):
                return node
            c = _ScalarPowers.constant(node.right)
            call = lambda f, *a: ast.Call(func=ast.Name(id=f, ctx=ast.Load()), args=list(a), keywords=[])  # noqa: E731
            if c is None:
                return call("_np_pow", node.left, node.right)
            if c == 2.0:
                return call("_np_square", node.left)
            if c == -1.0:
                return ast.BinOp(left=ast.Constant(1.0), op=ast.Div(), right=node.left)
            if c == 0.5:
                return call("_np_sqrt", node.left)
            return call("_np_pow", node.left, ast.Constant(c))

    T().visit(fd)
    ret.value = ast.Tuple(elts=ret.value.elts, ctx=ast.Load())
    fd.name = name
    fd.decorator_list = []
    ast.fix_missing_locations(tree)
    return ast.unparse(tree)


def _helpers(nb):
    import numpy as _np

    @nb.njit(cache=False, inline="always")
    def _np_square(a):
        return a * a

    @nb.njit(cache=False, inline="always")
    def _np_sqrt(a):
        return _np.sqrt(a)

    @nb.njit(cache=False, inline="always")
    def _np_pow(a, b):
        return _np.power(a, b)

    return {"_np_square": _np_square, "_np_sqrt": _np_sqrt, "_np_pow": _np_pow}


#: compiled code by its generated source (plus shapes): envs of the same configuration (a new
#: env instance per run or test) share one compilation
_BY_SOURCE: dict = {}


def scalar_function(fun, name: str = "_scalar"):
    """``fun`` (sympy's lambdify code) compiled by numba as a scalar function returning a tuple,
    or None (another form, or an expression numba cannot compile)."""
    nb = numba_module()
    src = _scalar_source(fun, name) if nb is not None else None
    if src is None:
        return None
    key = ("scalar", src)
    if key in _BY_SOURCE:
        return _BY_SOURCE[key]
    ns = dict(getattr(fun, "__globals__", {}))
    ns.update(_helpers(nb))
    try:
        exec(compile(src, f"<esrl.trajopt.kernels {name}>", "exec"), ns)  # sympy's generated code, rewritten
        f = nb.njit(cache=False)(ns[name])
    except Exception as e:  # noqa: BLE001 - numba cannot type it: the numpy function is used
        log.debug("trajopt kernels: %s not compiled (%s)", name, e)
        f = None
    _BY_SOURCE[key] = f
    return f


_ROWS_TEMPLATE = """
def rows(cols, out, idx):
    for j in range(cols.shape[1]):
        r = f({args})
{writes}
"""


class RowKernel:
    """A lambdified function of k scalar arguments returning R values, evaluated point by point
    by numba: ``kernel(cols (k, M), out (>R, M), idx (R,))`` writes value i of point j into
    out[idx[i], j] (constants included). Built by ``row_kernel``."""

    def __init__(self, f, n_args: int, n_out: int):
        nb = numba_module()
        args = ", ".join(f"cols[{a}, j]" for a in range(n_args))
        writes = "\n".join(f"        out[idx[{i}], j] = r[{i}]" for i in range(n_out))
        ns = {"f": f}
        exec(compile(_ROWS_TEMPLATE.format(args=args, writes=writes), "<esrl.trajopt.kernels rows>", "exec"), ns)
        self.n_args, self.n_out = n_args, n_out
        self._k = nb.njit(cache=False)(ns["rows"])

    def __call__(self, cols: np.ndarray, out: np.ndarray, idx: np.ndarray) -> None:
        self._k(cols, out, idx)


_ROW_CACHE: "weakref.WeakKeyDictionary" = weakref.WeakKeyDictionary()


def row_kernel(fun, n_args: int, check_points: np.ndarray):
    """A ``RowKernel`` of ``fun`` (sympy's lambdify code, ``n_args`` arguments), if its values on
    ``check_points`` (n_args, M) are bit-identical to ``fun``'s own (numpy); else None. Cached
    per function object (and compiled once per source text)."""
    try:
        return _ROW_CACHE[fun]
    except KeyError:
        pass
    kern = None
    f = scalar_function(fun)
    if f is not None:
        try:
            ref_rows = fun(*check_points)
            R = len(ref_rows)
            M = check_points.shape[1]
            ref = np.empty((R, M))
            for i, r in enumerate(ref_rows):
                ref[i] = r
            key = ("rows", _scalar_source(fun, "_scalar"), n_args, R)
            kern = _BY_SOURCE.get(key)
            if kern is None:
                kern = _BY_SOURCE[key] = RowKernel(f, n_args, R)
            got = np.full((R, M), np.nan)
            kern(np.ascontiguousarray(check_points, dtype=np.float64), got, np.arange(R))
            if not np.array_equal(got, ref, equal_nan=True):
                log.debug("trajopt kernels: compiled %s differs from numpy's; numpy is used", fun)
                kern = None
        except Exception as e:  # noqa: BLE001
            log.debug("trajopt kernels: %s not compiled (%s)", fun, e)
            kern = None
    _ROW_CACHE[fun] = kern
    return kern


# --- forward pass --------------------------------------------------------------------------------
_FORWARD_CACHE: "weakref.WeakKeyDictionary" = weakref.WeakKeyDictionary()

_FORWARD_TEMPLATE = """
def forward(Xt, Kt, ubt, lo, hi, Xn, Un, lv, all_live, has_live):
    N = Un.shape[0]
    BA = Un.shape[2]
    for r in range(BA):
        for k in range(N):
{body}
"""


def check_points(problem, M: int = 64, seed: int = 12345) -> np.ndarray:
    """(n + m, M) fixed states (the box and 10 % beyond; wrapped dims over [-pi, pi]) and actions
    at which a compiled function must reproduce the numpy one bit for bit."""
    rng = np.random.default_rng(seed)
    lo = np.where(np.isfinite(problem.x_low), problem.x_low, -np.pi)
    hi = np.where(np.isfinite(problem.x_high), problem.x_high, np.pi)
    X = rng.uniform(lo - 0.1 * (hi - lo), hi + 0.1 * (hi - lo), (M, problem.n))
    U = rng.uniform(problem.u_low, problem.u_high, (M, problem.m))
    return np.ascontiguousarray(np.concatenate([X, U], axis=1).T)


def forward_kernel(problem):
    """The compiled forward pass of ``problem`` (a function of the arrays of ``ilqr._forward``),
    or None where it does not apply: no fused sympy step (more than 6 states, or a large RK4
    expression), an env ``post_step`` in the model, or a compiled step that is not bit-identical
    to the numpy one on the check points. Cached per env (the step depends on the env only)."""
    p = problem
    if p._fused is None or p._custom_post:
        return None
    return _per_env(_FORWARD_CACHE, p.env, lambda: _build_forward(p))


def _per_env(cache, env, build):
    """``build()`` once per env (a weak key: a dropped env frees its kernels)."""
    try:
        return cache[env]
    except KeyError:
        kern = cache[env] = build()
        return kern


def _build_forward(p):
    nb = numba_module()
    if nb is None:
        return None
    n, m = p.n, p.m
    step = scalar_function(p._fused, "_step")
    if step is None:
        return None
    pts = check_points(p)
    ref = np.empty((n, pts.shape[1]))
    for i, row in enumerate(p._fused(*pts)):
        ref[i] = row
    got = np.empty_like(ref)
    try:
        for b in range(pts.shape[1]):
            got[:, b] = step(*pts[:, b])
    except Exception as e:  # noqa: BLE001
        log.debug("trajopt kernels: compiled step of %s failed (%s)", type(p.env).__name__, e)
        return None
    if not np.array_equal(got, ref, equal_nan=True):
        log.debug("trajopt kernels: compiled step of %s differs from numpy's; numpy forward pass",
                  type(p.env).__name__)
        return None
    body = []
    I = " " * 12
    for i in range(n):
        body.append(f"{I}dx{i} = Xn[k, {i}, r] - Xt[k, {i}, r]")
    for a in range(m):
        terms = " + ".join(f"Kt[k, {a}, {i}, r] * dx{i}" for i in range(n))
        # sum in add.reduce order, then + the feed-forward, then the clip (NaN-propagating)
        body.append(f"{I}u{a} = ({terms}) + ubt[k, {a}, r]" if n > 1 else f"{I}u{a} = {terms} + ubt[k, {a}, r]")
        body.append(f"{I}if u{a} < lo[{a}]:\n{I}    u{a} = lo[{a}]")
        body.append(f"{I}if u{a} > hi[{a}]:\n{I}    u{a} = hi[{a}]")
        body.append(f"{I}Un[k, {a}, r] = u{a}")
    args = ", ".join([f"Xn[k, {i}, r]" for i in range(n)] + [f"u{a}" for a in range(m)])
    body.append(f"{I}s = step({args})")
    body.append(f"{I}if has_live and not all_live[k] and not lv[k, r]:")
    for i in range(n):
        body.append(f"{I}    Xn[k + 1, {i}, r] = Xn[k, {i}, r]")
    body.append(f"{I}else:")
    for i in range(n):
        body.append(f"{I}    Xn[k + 1, {i}, r] = s[{i}]")
    code = _FORWARD_TEMPLATE.format(body="\n".join(body))
    key = ("forward", _scalar_source(p._fused, "_step"), code)
    if key not in _BY_SOURCE:
        kns = {"step": step}
        exec(compile(code, "<esrl.trajopt.kernels forward>", "exec"), kns)  # generated above
        _BY_SOURCE[key] = nb.njit(cache=False)(kns["forward"])
    return _BY_SOURCE[key]


# --- open-loop and goal-LQR rollouts on the env's own RK4 -----------------------------------------
_ROLLOUT_CACHE: "weakref.WeakKeyDictionary" = weakref.WeakKeyDictionary()


def _rk4_lines(n: int, m: int, substeps: int, indent: str) -> list[str]:
    """``Env._integrate_t`` on scalars: state x{i} -> x{i} after ``substeps`` RK4 steps, with
    f = the env's ``scalar_dynamics`` (params P) and the step sizes h05 = 0.5 h, h, h6 = h / 6
    (the same operations in the same order as the numpy rows)."""
    I = indent
    xs = ", ".join(f"x{i}" for i in range(n))
    us = ", ".join(f"u{a}" for a in range(m))
    ss = ", ".join(f"s{i}" for i in range(n))
    L = []
    for _ in range(substeps):
        L.append(f"{I}a_ = f(*P, {xs}, {us})")  # k1
        L += [f"{I}acc{i} = a_[{i}]" for i in range(n)]
        L += [f"{I}s{i} = acc{i} * h05 + x{i}" for i in range(n)]
        for step in ("h05", "h"):  # k2 (its stage point for k3), then k3 (for k4)
            L.append(f"{I}k_ = f(*P, {ss}, {us})")
            L += [f"{I}s{i} = k_[{i}] * {step} + x{i}" for i in range(n)]
            L += [f"{I}acc{i} = acc{i} + k_[{i}] * 2.0" for i in range(n)]
        L.append(f"{I}k_ = f(*P, {ss}, {us})")  # k4
        L += [f"{I}acc{i} = acc{i} + k_[{i}]" for i in range(n)]
        L += [f"{I}x{i} = acc{i} * h6 + x{i}" for i in range(n)]
    return L


_ROLLOUT_TEMPLATE = """
def rollout(X, U, live, has_live, P, h05, h, h6):
    B = U.shape[0]
    N = U.shape[1]
    for b in range(B):
        for k in range(N):
{load}
{rk4}
            if has_live and not live[b, k]:
{hold}
            else:
{store}

def lqr(X0, out, lens, K, ug, lo, hi, goal, wrap, P, h05, h, h6):
    J = X0.shape[0]
    N = out.shape[1]
    for j in range(J):
{load0}
        for k in range(N):
            if k >= lens[j]:
{feedback}
{uload}
            if k < N - 1:
{rk4b}
"""


def rollout_kernels(problem):
    """(rollout, lqr) compiled on the env's ``scalar_dynamics`` (see ``Env``), or None: no
    ``scalar_dynamics``, a ``post_step`` in the model, no ``dynamics_t`` RK4, or results that are
    not bit-identical to ``Problem.rollout`` / ``starts.lqr_rollouts`` on fixed check problems.
    ``rollout(X, U, live, has_live, ...)`` fills X[:, 1:] (X[:, 0] = x0); ``lqr(...)``: see
    ``starts.lqr_rollouts``. Cached per env."""
    p = problem
    env = p.env
    if numba_module() is None or getattr(env, "scalar_dynamics", None) is None or p._custom_post or not p._fast:
        return None
    return _per_env(_ROLLOUT_CACHE, env, lambda: _build_rollouts(p))


class _Rollouts:
    def __init__(self, p, rollout, lqr, f, params):
        self.rollout_k, self.lqr_k = rollout, lqr
        self.P = tuple(float(v) for v in params)
        h = p._h
        self.h05, self.h, self.h6 = 0.5 * h, h, h / 6.0
        self.n, self.m = p.n, p.m

    def rollout(self, x0, U, live=None):
        """``Problem.rollout`` (live None) / ``ilqr._rollout`` (live (B, N) bool)."""
        U = np.ascontiguousarray(U, dtype=np.float64)
        B, N = U.shape[:2]
        X = np.empty((B, N + 1, self.n))
        X[:, 0] = x0
        lv = np.ones((1, 1), dtype=bool) if live is None else np.ascontiguousarray(live, dtype=bool)
        self.rollout_k(X, U, lv, live is not None, self.P, self.h05, self.h, self.h6)
        return X

    def lqr(self, x0s, out, lens, K, ug, lo, hi, goal, wrap):
        self.lqr_k(np.ascontiguousarray(x0s, dtype=np.float64), out, np.ascontiguousarray(lens, dtype=np.int64),
                   np.ascontiguousarray(K, dtype=np.float64), ug, lo, hi, goal, wrap, self.P, self.h05, self.h, self.h6)


def _build_rollouts(p):
    nb = numba_module()
    env = p.env
    n, m = p.n, p.m
    try:
        f_py, params = env.scalar_dynamics()
        fkey = ("scalar_dynamics", f_py)
        if fkey not in _BY_SOURCE:
            _BY_SOURCE[fkey] = nb.njit(cache=False)(f_py)
        f = _BY_SOURCE[fkey]
    except Exception as e:  # noqa: BLE001
        log.debug("trajopt kernels: no compiled rollouts for %s (%s)", type(env).__name__, e)
        return None
    I3, I4, I2 = " " * 12, " " * 16, " " * 8
    sub = int(env.config.substeps)
    load = "\n".join([f"{I3}x{i} = X[b, k, {i}]" for i in range(n)] + [f"{I3}u{a} = U[b, k, {a}]" for a in range(m)])
    hold = "\n".join(f"{I4}X[b, k + 1, {i}] = X[b, k, {i}]" for i in range(n))
    store = "\n".join(f"{I4}X[b, k + 1, {i}] = x{i}" for i in range(n))
    load0 = "\n".join(f"{I2}x{i} = X0[j, {i}]" for i in range(n))
    fb = []
    for i in range(n):
        fb.append(f"{I4}d{i} = x{i} - goal[{i}]")
        fb.append(f"{I4}if wrap[{i}]:\n{I4}    d{i} = (d{i} + np.pi) % (2.0 * np.pi) - np.pi")
    for a in range(m):
        # (d[:, None, :] * K[None]).sum(axis=2): numpy's reduction of a contiguous row (the
        # first term, then the rest summed from 0.0); checked against numpy below
        rest = "".join(f" + d{i} * K[{a}, {i}]" for i in range(1, n))
        fb.append(f"{I4}fb{a} = d0 * K[{a}, 0] + (0.0{rest})" if n > 1 else f"{I4}fb{a} = d0 * K[{a}, 0]")
        fb.append(f"{I4}v{a} = ug[{a}] - fb{a}")
        fb.append(f"{I4}if v{a} < lo[{a}]:\n{I4}    v{a} = lo[{a}]")
        fb.append(f"{I4}if v{a} > hi[{a}]:\n{I4}    v{a} = hi[{a}]")
        fb.append(f"{I4}out[j, k, {a}] = v{a}")
    uload = "\n".join(f"{I3}u{a} = out[j, k, {a}]" for a in range(m))
    code = _ROLLOUT_TEMPLATE.format(load=load, rk4="\n".join(_rk4_lines(n, m, sub, I3)), hold=hold, store=store,
                                    load0=load0, feedback="\n".join(fb), uload=uload,
                                    rk4b="\n".join(_rk4_lines(n, m, sub, I4)))
    ns = {"f": f, "np": np}
    try:
        key = ("rollouts", f_py, code)
        if key not in _BY_SOURCE:
            exec(compile(code, "<esrl.trajopt.kernels rollouts>", "exec"), ns)  # generated above
            _BY_SOURCE[key] = (nb.njit(cache=False)(ns["rollout"]), nb.njit(cache=False)(ns["lqr"]))
        kern = _Rollouts(p, *_BY_SOURCE[key], f, params)
        if not _rollouts_match(p, kern):
            log.debug("trajopt kernels: compiled rollouts of %s differ from numpy's; numpy is used",
                      type(env).__name__)
            return None
    except Exception as e:  # noqa: BLE001
        log.debug("trajopt kernels: no compiled rollouts for %s (%s)", type(env).__name__, e)
        return None
    return kern


def _rollouts_match(p, kern) -> bool:
    """The compiled rollouts against numpy's on fixed random problems (bit for bit)."""
    from esrl.trajopt import starts as starts_mod

    pts = check_points(p, M=16, seed=777)
    x0 = np.ascontiguousarray(pts[:p.n].T)
    rng = np.random.default_rng(778)
    N = 40
    U = rng.uniform(p.u_low, p.u_high, (len(x0), N, p.m))
    X_np = np.empty((len(x0), N + 1, p.n))
    X_np[:, 0] = x0
    for k in range(N):
        X_np[:, k + 1] = p.step(X_np[:, k], U[:, k])
    if not np.array_equal(kern.rollout(x0, U), X_np, equal_nan=True):
        return False
    live = np.arange(N)[None, :] < rng.integers(1, N + 1, len(x0))[:, None]
    Xl = np.empty_like(X_np)
    Xl[:, 0] = x0
    for k in range(N):
        Xl[:, k + 1] = np.where(live[:, k, None], p.step(Xl[:, k], U[:, k]), Xl[:, k])
    if not np.array_equal(kern.rollout(x0, U, live), Xl, equal_nan=True):
        return False
    Us = [U[j, :int(L)] for j, L in enumerate(rng.integers(0, N + 1, len(x0)))]
    a = starts_mod.lqr_rollouts(p.env, p, x0, N, Us, kernel="numpy")
    b = starts_mod.lqr_rollouts(p.env, p, x0, N, Us, kernel="numba", _kern=kern)
    return bool(np.array_equal(a, b, equal_nan=True))
