"""Compiled (numba) per-step kernels of the box-iLQR passes for small systems with one action.

The backward and forward passes of ``esrl.trajopt.ilqr`` are Python loops over the N steps; on
the numpy layout every step costs ~80 numpy calls (~0.2 ms whatever the batch size), so for the
2-state pendulum the solver time is almost all call overhead. These kernels run the same
recursions as compiled loops over (trajectory, step):

* ``backward_m1``: the Riccati recursion of ``ilqr._backward`` for m = 1 (closed-form box QP);
* ``forward_kernel(problem)``: the closed-loop line-search rollouts of ``ilqr._forward``, with the
  env's fused RK4 step (the sympy expression of ``problem.fused_step``) compiled into the loop.

Same numbers, bit for bit: every sum runs in the order numpy's ``add.reduce`` takes over a
non-contiguous axis (first term, then each further one), every product, division, clip and
comparison is the same IEEE operation (numba compiles without fast-math, so nothing is
reassociated or fused), and NaN propagates as through ``np.maximum`` / ``np.minimum``. The
compiled RK4 step is checked against the numpy one on fixed points when it is built; if any
bit differs (a libm that differs from numpy's ufuncs, an integer power evaluated differently)
the numpy step is used instead. ``tests/trajopt/test_kernels.py`` compares both passes with the
numpy ones.

numba is a dependency of esrl (pyproject.toml); without it (or with ``solver.kernel = numpy``)
the numpy passes run. Nothing is cached on disk (``cache=False``): the kernels are compiled once
per process (about 1-2 s, on first use), so no file is written and none is loaded.
"""
from __future__ import annotations

import inspect
import logging
import re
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


def check_kernel(kernel: str) -> str:
    if kernel not in KERNELS:
        raise ConfigError(f"solver.kernel = {kernel!r} is invalid; valid: {', '.join(KERNELS)}")
    return kernel


def use_numba(kernel: str) -> bool:
    """Whether the compiled kernels are to be used for ``solver.kernel``: ``numpy`` never, ``auto``
    if numba can be imported, ``numba`` always (a ConfigError if it is not installed)."""
    check_kernel(kernel)
    if kernel == "numpy":
        return False
    if numba_module() is None:
        if kernel == "numba":
            raise ConfigError("solver.kernel = 'numba' needs the numba package (pip install numba); "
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


# --- forward pass --------------------------------------------------------------------------------
_FORWARD_CACHE: "weakref.WeakKeyDictionary" = weakref.WeakKeyDictionary()

_FORWARD_TEMPLATE = '''
def forward(Xt, Kt, ubt, lo, hi, Xn, Un, lv, all_live, has_live):
    N = Un.shape[0]
    BA = Un.shape[2]
    for r in range(BA):
        for k in range(N):
{body}
'''


def _step_source(fused) -> str | None:
    """The source of ``fused`` (sympy's lambdify of the RK4 step) with ``return [..]`` turned
    into a tuple, or None if it does not have the expected form."""
    try:
        src = inspect.getsource(fused)
    except (OSError, TypeError):
        return None
    lines = src.rstrip().split("\n")
    if not lines or not re.match(r"^def _lambdifygenerated\(", lines[0]):
        return None
    last = lines[-1]
    m = re.match(r"^(\s+)return \[(.*)\]$", last)
    if m is None:
        return None
    lines[-1] = f"{m.group(1)}return ({m.group(2)},)"
    return "\n".join(lines).replace("def _lambdifygenerated(", "def _step(", 1)


def _check_points(problem, M: int = 64) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(12345)
    lo = np.where(np.isfinite(problem.x_low), problem.x_low, -np.pi)
    hi = np.where(np.isfinite(problem.x_high), problem.x_high, np.pi)
    X = rng.uniform(lo - 0.1 * (hi - lo), hi + 0.1 * (hi - lo), (M, problem.n))
    U = rng.uniform(problem.u_low, problem.u_high, (M, problem.m))
    return X, U


def forward_kernel(problem):
    """The compiled forward pass of ``problem`` (a function of the arrays of ``ilqr._forward``),
    or None where it does not apply: no fused sympy step (more than 6 states, or a large RK4
    expression), an env ``post_step`` in the model, or a compiled step that is not bit-identical
    to the numpy one on the check points. Cached per env (the step depends on the env only)."""
    p = problem
    if p._fused is None or p._custom_post:
        return None
    env = p.env
    try:
        return _FORWARD_CACHE[env]
    except KeyError:
        pass
    except TypeError:  # pragma: no cover - envs are weak-referenceable
        return None
    kern = _build_forward(p)
    try:
        _FORWARD_CACHE[env] = kern
    except TypeError:  # pragma: no cover
        pass
    return kern


def _build_forward(p):
    nb = numba_module()
    src = _step_source(p._fused)
    if nb is None or src is None:
        return None
    n, m = p.n, p.m
    ns = dict(p._fused.__globals__)
    try:
        exec(compile(src, "<esrl.trajopt.kernels step>", "exec"), ns)  # sympy's own generated code
        step = nb.njit(cache=False)(ns["_step"])
        # the step alone, against the numpy one (bit for bit)
        X, U = _check_points(p)
        ref = np.empty((n, len(X)))
        for i, row in enumerate(p._fused(*np.ascontiguousarray(X.T), *np.ascontiguousarray(U.T))):
            ref[i] = row
        got = np.empty_like(ref)
        for b in range(len(X)):
            got[:, b] = step(*X[b], *U[b])
    except Exception as e:  # noqa: BLE001 - an expression numba cannot type: numpy step
        log.debug("trajopt kernels: no compiled step for %s (%s)", type(p.env).__name__, e)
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
    kns = {"step": step}
    exec(compile(code, "<esrl.trajopt.kernels forward>", "exec"), kns)  # generated above
    return nb.njit(cache=False)(kns["forward"])
