"""Compiled (numba) plan rollouts of the prediction model and their adjoint products, for RSPD.

Every evaluation of RSPD's objective rolls N plans of H actions out through the prediction model
x_k = f^s(x_{k-1}, u_k) (:class:`esrl.derivers.model_step.ModelStep`) and, for the gradient, needs
the vector-Jacobian products lambda . dx_k/dx_{k-1} and lambda . dx_k/du_k of the adjoint pass
(``rspd.plan_value_and_grad``). The numpy path forms the dense step Jacobians by the chain rule
through the RK4 stages (three n x n x n matrix products per step) with about a hundred numpy calls
on (N,) rows per stage: on the drone (n = 12, N = 100, H = 32) that was 36 ms of a 42 ms
evaluation, almost all call overhead. Here instead:

* forward (:meth:`StageRollout.rollout`): one compiled call for all rows and steps. At every
  stage point it evaluates F and the entries of [dF/dx, dF/du] that are not identically zero
  (sympy's lambdify code of ``ModelStep._fj``, compiled as scalar code by
  :func:`esrl.trajopt.kernels.scalar_function`) and keeps the varying Jacobian entries on a tape;
* backward (:meth:`StageTape.vjp`): reverse mode through the Euler / RK4 stages of one step, with
  the sparse stage Jacobians from the tape. The step Jacobians themselves are never formed.

For RK4, x' = x + h/6 (k1 + 2 k2 + 2 k3 + k4) with k_s = F(y_s, u), y_1 = x, y_2 = x + h/2 k1,
y_3 = x + h/2 k2, y_4 = x + h k3, the adjoint of x' being lambda:

    a4 = h/6 lambda,               z4 = a4 A4
    a3 = h/3 lambda + h z4,        z3 = a3 A3
    a2 = h/3 lambda + h/2 z3,      z2 = a2 A2
    a1 = h/6 lambda + h/2 z2,      z1 = a1 A1
    lambda . dx'/dx = lambda + z1 + z2 + z3 + z4,   lambda . dx'/du = sum_s a_s B_s

(A_s = dF/dx, B_s = dF/du at stage s); for Euler, a = h lambda: lambda + a A and a B. With several
substeps the same runs backwards over them. The wrap of angles has derivative 1 (as in ModelStep).

The results equal the numpy path's up to rounding (the sums run in another order, sin/cos come
from the C library instead of numpy's own routines), not bit for bit: ``deriver.kernel=numpy``
keeps the numpy path. The compiled F / Jacobian is checked against the numpy one on fixed points
when it is built; if it differs beyond rounding, or numba cannot compile it, there is no compiled
rollout (``build`` returns None) and the numpy path is used. Nothing is cached on disk.
"""
from __future__ import annotations

import logging
import weakref

import numpy as np

log = logging.getLogger(__name__)

#: relative agreement the compiled F and Jacobian must reach against numpy's on the check points
CHECK_RTOL = 1e-12

_FILL_TEMPLATE = """
def fill(buf, y, u):
    r = f({args})
{writes}
"""


class StageTape:
    """The varying stage-Jacobian entries of one compiled rollout: ``vals`` (Hm, N, S, Q) with S
    stages per step (4 x substeps for RK4, substeps for Euler) and Q entries a stage."""

    def __init__(self, owner: "StageRollout", vals: np.ndarray, L: np.ndarray):
        self._owner = owner
        self.vals = vals
        self.L = L  # the rollout's lengths: steps k >= L_i of row i have zero Jacobians

    def vjp(self, k: int, lam: np.ndarray):
        """(lambda . dx_{k+1}/du_{k+1} (N, m), lambda . dx_{k+1}/dx_k (N, n)) for step index k
        (0-based: the step from x_k to x_{k+1}); zero for rows whose plan is shorter."""
        o = self._owner
        lam = np.ascontiguousarray(lam, dtype=np.float64)
        g = np.empty((lam.shape[0], o.m))
        out = np.empty_like(lam)
        o._k.vjp(self.vals, int(k), self.L, lam, out, g, *o._spec)
        return g, out

    def adjoint(self, L, term, drdx, drdu, path_weight, Rs, AXN, AX, AU, dpen, J, G) -> None:
        """The whole backward pass of ``rspd.plan_value_and_grad`` in one compiled call: G (N, H, m)
        and the path rewards of J (N,) filled in place, with the same arithmetic per row (G = 0
        beyond a row's length). ``Rs``, ``AXN``, ``AX``, ``AU`` are None when path_weight is 0,
        ``dpen`` None without a penalty."""
        o = self._owner
        c = lambda a, nd: np.zeros((1,) * nd) if a is None else np.ascontiguousarray(a, dtype=np.float64)  # noqa: E731
        o._k.adjoint(self.vals, self.L, np.ascontiguousarray(L, dtype=np.int64), c(term, 2), c(drdx, 2), c(drdu, 2),
                     float(path_weight), c(Rs, 2), c(AXN, 3), c(AX, 3), c(AU, 3), c(dpen, 3), dpen is not None,
                     J, G, *o._spec)


class StageRollout:
    """The compiled rollout of one ModelStep (see the module docstring); made by ``build``."""

    def __init__(self, ms, kernels, spec: tuple, n_stage_entries: int):
        self.n, self.m = ms.n, ms.m
        self.S = (4 if ms.method == "rk4" else 1) * int(ms.substeps)
        self.Q = n_stage_entries
        self._k = kernels
        self._spec = spec

    def rollout(self, X0: np.ndarray, P: np.ndarray, L: np.ndarray, jacobians: bool):
        """States x_0..x_Hm (Hm + 1, N, n) of plans P (N, H, m) with lengths L from X0 (rows
        beyond their length hold their last state), and with ``jacobians`` the StageTape."""
        X0 = np.ascontiguousarray(X0, dtype=np.float64)
        P = np.ascontiguousarray(P, dtype=np.float64)
        L = np.ascontiguousarray(L, dtype=np.int64)
        Hm = int(L.max())
        xs = np.empty((Hm + 1, X0.shape[0], self.n))
        tape = np.empty((Hm, X0.shape[0], self.S, self.Q)) if jacobians else np.zeros((1, 1, 1, 1))
        self._k.forward(X0, P, L, xs, tape, bool(jacobians), *self._spec)
        return xs, (StageTape(self, tape, L) if jacobians else None)


class _Kernels:
    """forward / vjp / adjoint compiled around one ``fill(buf, y, u)`` (F and its Jacobian
    entries at a point, written into buf). The model's numbers (step h, substeps, method, wrapped
    dims, the Jacobian's sparsity) are run-time arguments, the ``spec`` of StageRollout:
    (h, substeps, rk4, wrap, const_buf, jvar_pos, jr, jc, cr, cc, cv)."""

    def __init__(self, fill, n: int, m: int):
        from esrl.trajopt.kernels import numba_module

        nb = numba_module()
        two_pi, pi = 2.0 * np.pi, np.pi

        @nb.njit(cache=False)
        def record(tape, k, i, s, buf, record_it, jvar_pos):
            if record_it:
                for q in range(jvar_pos.shape[0]):
                    tape[k, i, s, q] = buf[jvar_pos[q]]

        @nb.njit(cache=False)
        def forward(X0, P, L, xs, tape, record_it, h, substeps, rk4, wrap, const_buf, jvar_pos, jr, jc, cr, cc, cv):
            N = X0.shape[0]
            Hm = xs.shape[0] - 1
            buf = const_buf.copy()
            x, y, acc = np.empty(n), np.empty(n), np.empty(n)
            for i in range(N):
                for j in range(n):
                    x[j] = X0[i, j]
                    xs[0, i, j] = x[j]
                for k in range(Hm):
                    if k < L[i]:
                        u = P[i, k]
                        for sub in range(substeps):
                            if rk4:  # x + h/6 (k1 + 2 k2 + 2 k3 + k4), summed in ModelStep's order
                                s0 = 4 * sub
                                fill(buf, x, u)
                                record(tape, k, i, s0, buf, record_it, jvar_pos)
                                for j in range(n):
                                    acc[j] = buf[j]
                                    y[j] = x[j] + (0.5 * h) * buf[j]
                                fill(buf, y, u)
                                record(tape, k, i, s0 + 1, buf, record_it, jvar_pos)
                                for j in range(n):
                                    acc[j] += 2.0 * buf[j]
                                    y[j] = x[j] + (0.5 * h) * buf[j]
                                fill(buf, y, u)
                                record(tape, k, i, s0 + 2, buf, record_it, jvar_pos)
                                for j in range(n):
                                    acc[j] += 2.0 * buf[j]
                                    y[j] = x[j] + h * buf[j]
                                fill(buf, y, u)
                                record(tape, k, i, s0 + 3, buf, record_it, jvar_pos)
                                for j in range(n):
                                    acc[j] += buf[j]
                                    x[j] = x[j] + (h / 6.0) * acc[j]
                            else:
                                fill(buf, x, u)
                                record(tape, k, i, sub, buf, record_it, jvar_pos)
                                for j in range(n):
                                    x[j] = x[j] + h * buf[j]
                        for w in range(wrap.shape[0]):
                            d = wrap[w]
                            x[d] = (x[d] + pi) % two_pi - pi
                    for j in range(n):
                        xs[k + 1, i, j] = x[j]

        @nb.njit(cache=False)
        def stage_vjp(a, vals, k, i, s, z, g, jr, jc, cr, cc, cv):
            # z = a . A_s, g += a . B_s (A_s, B_s the stage's dF/dx, dF/du: the taped and constant entries)
            for j in range(n):
                z[j] = 0.0
            # the taped entries are ordered row-major, so the x-part (jc < n) of a row comes first
            for q in range(jr.shape[0]):
                c = jc[q]
                if c < n:
                    z[c] += a[jr[q]] * vals[k, i, s, q]
                else:
                    g[c - n] += a[jr[q]] * vals[k, i, s, q]
            for q in range(cr.shape[0]):
                v = a[cr[q]] * cv[q]
                c = cc[q]
                if c < n:
                    z[c] += v
                else:
                    g[c - n] += v

        @nb.njit(cache=False)
        def row_step_vjp(vals, k, i, l_, gi, a, z1, z2, z3, z4, h, substeps, rk4, jr, jc, cr, cc, cv):
            # l_ <- l_ . dx_{k+1}/dx_k and gi += l_ . dx_{k+1}/du_{k+1} (l_ on entry), row i
            for sub in range(substeps - 1, -1, -1):
                if rk4:
                    s0 = 4 * sub
                    for j in range(n):
                        a[j] = (h / 6.0) * l_[j]
                    stage_vjp(a, vals, k, i, s0 + 3, z4, gi, jr, jc, cr, cc, cv)
                    for j in range(n):
                        a[j] = (h / 3.0) * l_[j] + h * z4[j]
                    stage_vjp(a, vals, k, i, s0 + 2, z3, gi, jr, jc, cr, cc, cv)
                    for j in range(n):
                        a[j] = (h / 3.0) * l_[j] + (0.5 * h) * z3[j]
                    stage_vjp(a, vals, k, i, s0 + 1, z2, gi, jr, jc, cr, cc, cv)
                    for j in range(n):
                        a[j] = (h / 6.0) * l_[j] + (0.5 * h) * z2[j]
                    stage_vjp(a, vals, k, i, s0, z1, gi, jr, jc, cr, cc, cv)
                    for j in range(n):
                        l_[j] = l_[j] + z1[j] + z2[j] + z3[j] + z4[j]
                else:
                    for j in range(n):
                        a[j] = h * l_[j]
                    stage_vjp(a, vals, k, i, sub, z1, gi, jr, jc, cr, cc, cv)
                    for j in range(n):
                        l_[j] = l_[j] + z1[j]

        @nb.njit(cache=False)
        def vjp(vals, k, L, lam, out, g, h, substeps, rk4, wrap, const_buf, jvar_pos, jr, jc, cr, cc, cv):
            l_, a = np.empty(n), np.empty(n)
            z1, z2, z3, z4 = np.empty(n), np.empty(n), np.empty(n), np.empty(n)
            gi = np.empty(m)
            for i in range(lam.shape[0]):
                for j in range(n):
                    l_[j] = lam[i, j] if k < L[i] else 0.0
                for j in range(m):
                    gi[j] = 0.0
                if k < L[i]:
                    row_step_vjp(vals, k, i, l_, gi, a, z1, z2, z3, z4, h, substeps, rk4, jr, jc, cr, cc, cv)
                for j in range(n):
                    out[i, j] = l_[j]
                for j in range(m):
                    g[i, j] = gi[j]

        @nb.njit(cache=False)
        def adjoint(vals, Lroll, L, term, drdx, drdu, pw, Rs, AXN, AX, AU, dpen, use_pen, J, G,
                    h, substeps, rk4, wrap, const_buf, jvar_pos, jr, jc, cr, cc, cv):
            # the backward loop of rspd.plan_value_and_grad, row by row (the rows are independent)
            l_, a = np.empty(n), np.empty(n)
            z1, z2, z3, z4 = np.empty(n), np.empty(n), np.empty(n), np.empty(n)
            gi = np.empty(m)
            for i in range(L.shape[0]):
                Li = L[i]
                for j in range(n):
                    l_[j] = 0.0
                for k in range(Li, 0, -1):
                    if use_pen:
                        for j in range(n):
                            l_[j] -= dpen[k - 1, i, j]
                    end = k == Li
                    if end:
                        for j in range(n):
                            l_[j] += term[i, j]
                    elif pw != 0.0:
                        J[i] += pw * Rs[k - 1, i]
                        for j in range(n):
                            l_[j] += pw * AXN[k - 1, i, j]
                    for j in range(m):
                        gi[j] = 0.0
                    if k - 1 < Lroll[i]:
                        row_step_vjp(vals, k - 1, i, l_, gi, a, z1, z2, z3, z4, h, substeps, rk4, jr, jc, cr, cc, cv)
                    else:
                        for j in range(n):
                            l_[j] = 0.0
                    if end:
                        for j in range(m):
                            G[i, k - 1, j] = gi[j] + drdu[i, j]
                        for j in range(n):
                            l_[j] += drdx[i, j]
                    elif pw != 0.0:
                        for j in range(m):
                            G[i, k - 1, j] = gi[j] + pw * AU[k - 1, i, j]
                        for j in range(n):
                            l_[j] += pw * AX[k - 1, i, j]
                    else:
                        for j in range(m):
                            G[i, k - 1, j] = gi[j]

        self.forward, self.vjp, self.adjoint = forward, vjp, adjoint


#: compiled kernels by the generated fill source: ModelSteps of the same F (any method, step or
#: substeps; a new env instance per run or test) share one compilation
_KERNELS: dict = {}
_CACHE: "weakref.WeakKeyDictionary" = weakref.WeakKeyDictionary()


def build(ms) -> StageRollout | None:
    """The compiled rollout of ModelStep ``ms``, or None (no numba, an expression numba cannot
    compile, or a compiled F / Jacobian that differs from numpy's beyond CHECK_RTOL). Cached per
    ModelStep, the compiled code per F."""
    try:
        return _CACHE[ms]
    except KeyError:
        pass
    try:
        ro = _build(ms)
    except Exception as e:  # noqa: BLE001 - anything numba cannot do: the numpy path is used
        log.debug("compiled rollout of %r not built (%s)", ms, e)
        ro = None
    _CACHE[ms] = ro
    return ro


def _build(ms) -> StageRollout | None:
    from esrl.trajopt.kernels import _scalar_source, numba_module, scalar_function

    nb = numba_module()
    fj = ms._fj
    if nb is None or fj._f is None:
        return None
    n, m = ms.n, ms.m
    args = ", ".join([f"y[{j}]" for j in range(n)] + [f"u[{j}]" for j in range(m)])
    writes = "\n".join(f"    buf[{int(e)}] = r[{q}]" for q, e in enumerate(fj.var_idx))
    fill_src = _FILL_TEMPLATE.format(args=args, writes=writes)
    const_buf = np.zeros(fj.size)  # F and the Jacobian entries; the constant ones filled once
    const_buf[fj.const_idx] = fj.const_val
    key = (_scalar_source(fj._f, "_fj_scalar"), fill_src, n, m)
    if key not in _KERNELS:
        f = scalar_function(fj._f, "_fj_scalar")
        kernels = None
        if f is not None:
            ns = {"f": f}
            exec(compile(fill_src, "<esrl.derivers.compiled_rollout fill>", "exec"), ns)  # generated above
            fill = nb.njit(cache=False)(ns["fill"])
            if _fill_matches(ms, fill, const_buf):
                kernels = _Kernels(fill, n, m)
        _KERNELS[key] = kernels
    kernels = _KERNELS[key]
    if kernels is None:
        return None
    nc = n + m  # Jacobian entry e >= n is (row, col) = divmod(e - n, n + m) of [dF/dx, dF/du]
    jvar = np.array([e for e in fj.var_idx if e >= n], dtype=np.int64)
    jconst = [(int(e), float(v)) for e, v in zip(fj.const_idx, fj.const_val) if e >= n]
    jr, jc = (jvar - n) // nc, (jvar - n) % nc
    cr = np.array([(e - n) // nc for e, _ in jconst], dtype=np.int64)
    cc = np.array([(e - n) % nc for e, _ in jconst], dtype=np.int64)
    cv = np.array([v for _, v in jconst], dtype=np.float64)
    spec = (float(ms.h), int(ms.substeps), ms.method == "rk4", np.asarray(ms._wrap_idx, dtype=np.int64),
            const_buf, jvar, jr, jc, cr, cc, cv)
    return StageRollout(ms, kernels, spec, len(jvar))


def _fill_matches(ms, fill, const_buf) -> bool:
    """The compiled F / Jacobian equals numpy's (``ms._fj``) within CHECK_RTOL on fixed points
    (the state box and 10 % beyond it, actions in the action box)."""
    env = ms.env
    rng = np.random.default_rng(12345)
    lo = np.asarray(env.state_low, dtype=np.float64)
    hi = np.asarray(env.state_high, dtype=np.float64)
    lo, hi = np.where(np.isfinite(lo), lo, -np.pi), np.where(np.isfinite(hi), hi, np.pi)
    X = rng.uniform(lo - 0.1 * (hi - lo), hi + 0.1 * (hi - lo), (32, ms.n))
    U = rng.uniform(np.asarray(env.action_low, dtype=np.float64), np.asarray(env.action_high, dtype=np.float64),
                    (32, ms.m))
    F, Jx, Ju = ms._fj(X, U)
    ref = np.concatenate([F, np.concatenate([Jx, Ju], axis=2).reshape(32, -1)], axis=1)
    got = np.empty_like(ref)
    buf = const_buf.copy()
    for b in range(32):
        fill(buf, np.ascontiguousarray(X[b]), np.ascontiguousarray(U[b]))
        got[b] = buf
    ok = np.allclose(got, ref, rtol=CHECK_RTOL, atol=CHECK_RTOL * max(1.0, float(np.max(np.abs(ref)))))
    if not ok:
        log.warning("compiled rollout of %r: F / Jacobian differ from numpy's by %.3g; the numpy path is used",
                    ms, float(np.max(np.abs(got - ref))))
    return bool(ok)
