"""Quasi-symbolic policy derivation (QSPD), thesis section 2.2.5, Algorithm 3, (2.4)-(2.6):

    u_k = argmax_{u in U} R^s(x_k, u),   R^s(x, u) = rho(x, u, f^s(x, u)) + gamma V(f^s(x, u)),

with the exact gradient

    dR/du = d rho/du + (d rho/dx' + gamma grad V(x')) . d f^s/du,    x' = f^s(x, u),

from the prediction model's Jacobian (:class:`esrl.derivers.model_step.ModelStep`: forward Euler
as in the thesis, or the exact RK4 step) and the V model's ``grad``.

Optimiser (a documented substitute for Matlab's trust-region-reflective fmincon). scipy's
``minimize(method="trust-constr")`` runs one state at a time with a large Python overhead per
iteration: measured on this machine for one 1-D pendulum decision (load ~2), ~60 ms with
trust-constr and ~30 ms with L-BFGS-B, against a 2 ms per decision target. So the box-constrained
maximisation is done by :func:`maximize_box`, a *batched projected quasi-Newton method* on all
rows (states x starts) at once: the two-metric projection method of Bertsekas (Gafni & Bertsekas
1984; Bertsekas, "Projected Newton methods for optimization problems with simple constraints",
1982), i.e. quasi-Newton steps on the free variables and the bound-active variables held, with a
projected Armijo line search. It is the quasi-Newton principle of scipy's L-BFGS-B (bounded BFGS
with the exact gradient) vectorised over states; the step-length cap below plays the role of the
trust region of TRR. Each fg call evaluates the model step with Jacobians, the reward gradients
and V's gradient for every unfinished row in one batch; the cost per call is linear in the number
of action dimensions m (the Jacobian has m columns) and the iteration count of quasi-Newton
methods grows mildly with m, unlike the 3^m of Baseline. Details:

* variables are scaled to z in [0, 1]^d per row (z = (u - u_L)/(u_H - u_L)); fixed dims
  (u_L = u_H) are held;
* active set: z_j within eps of a bound with the gradient pushing outwards, eps = min(1e-3,
  ||z - P(z - grad)||_inf) (Bertsekas' eps-active set); those variables stay on the bound;
* metric on the free variables: for d <= 16 a dense BFGS Hessian approximation per row with
  Powell damping (always positive definite; the first one scaled by y.y / s.y, Nocedal & Wright
  (6.20)), the free block solved directly; for larger d (RSPD plans) the L-BFGS two-loop
  recursion on the free coordinates of the stored pairs (pairs with s.y <= 0 there skipped,
  initial scaling s.y / y.y of the newest valid pair); with no curvature yet, the metric carried
  over from the previous decision of the same row if given (``warm``), else a first step of
  ``init_step`` of the box along the largest gradient coordinate; a non-descent direction falls
  back to the scaled gradient;
* step-length cap (a trust radius in box units, inf-norm): the first trial of an iteration is
  at most the cap, which doubles after a first-trial success and otherwise becomes the step that
  was accepted (it keeps long-horizon plans from overshooting into diverging predictions);
* line search on the projection arc z(a) = P(z + a d): Armijo with c1 = 1e-4 on the actual
  projected step, backtracking by safeguarded quadratic interpolation (factor in [0.1, 0.5]);
  a row whose line search fails ``max_backtracks`` times keeps its point and stops (stalled);
* rows advance asynchronously: one call evaluates every unfinished row at its pending trial
  (a new iteration's first trial or a backtracking one), so the number of calls is the largest
  per-row number of trials;
* a row stops when its relative ascent is below ``ftol``, its step below ``xtol`` (in box
  units) or its projected gradient below ``gtol * max(1, |f|)``; or after ``max_iter``;
* side trials and flat stops (``vertex``, ``segment``, ``predicted_stop``; on for QSPD): beside
  a new iteration's first trial, the same call evaluates the vertex at the end of the projected
  steepest-ascent arc and the point where a bent step first meets a bound, and the best point
  that passes the Armijo test is taken; rows stop when a step promises, or a rejected trial
  shows, less than ``ftol`` ascent. Measured on Magman5 with SR V models (50 states, 2 starts):
  the batched calls per decision fell from 11-13 to 3-4.5 at equal returns, as the call count is
  the slowest row's and those rows were bang-bang maxima reached one bound per iteration and
  line searches backtracking in the V's rounding noise;
* kinks: an ``abs`` reward's action term -w |u - u_des| is not differentiable at u_des, where
  the numeric subgradient sign(0) = 0 misleads quasi-Newton steps (they zig-zag around the
  kink). With ``exact_kinks`` the smooth part is optimised with the kink term handled as in
  OWL-QN (Andrew & Gao 2007): pseudo-gradient (the one-sided derivative that ascends, or 0),
  direction components aligned with it, and trial points that stop on a kink instead of crossing
  it within one step; u = u_des exactly is then found in a few iterations.

The result never has a lower objective than its start (every accepted step is an ascent step).

Starts (Algorithm 3 gives one; several are the usual remedy for local maxima): the best point of a
coarse set of actions (``coarse_points`` levels per dimension) and the previous action of the
same episode (row), falling back to the second best coarse point at the first step. The coarse set
grows linearly with m: design ``"axes"`` (default) is the box centre plus, for every action
dimension, the ``coarse_points`` levels of that dimension with the others at the centre, i.e.
1 + m (p - 1) points for odd p; ``"full"`` is the p^m tensor grid (refused above
``max_coarse``). The best of all optimised starts is applied.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from esrl.derivers import bellman
from esrl.derivers.base import Deriver
from esrl.derivers.baseline import check_gamma
from esrl.derivers.model_step import ModelStep, check_method, require_symbolic, value_and_grad
from esrl.registry import ConfigError, register


# --------------------------------------------------------------------------------------------------
# the batched bounded quasi-Newton optimiser (shared with cheby and rspd)
# --------------------------------------------------------------------------------------------------
@dataclass
class BoxResult:
    u: np.ndarray           # (N, d) maximisers
    f: np.ndarray           # (N,) objective values there
    iterations: np.ndarray  # (N,) accepted iterations per row
    warm: np.ndarray        # per-row curvature to warm-start the next call: (N, d, d) or (N,)
    n_calls: int            # batched fg calls
    n_rows: int             # rows evaluated in total (sum over calls)


_add_reduce = np.add.reduce


def _dot(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Row-wise dot products (k, d) x (k, d) -> (k,)."""
    return _add_reduce(a * b, axis=1)


def _clip01(a: np.ndarray) -> np.ndarray:
    return np.minimum(np.maximum(a, 0.0), 1.0)


def maximize_box(fg: Callable[[np.ndarray, np.ndarray], tuple[np.ndarray, np.ndarray]],
                 U0: np.ndarray, lo, hi, **options) -> BoxResult:
    """Maximise N independent smooth objectives over boxes, batched (see the module docstring).

    ``fg(U, rows)`` returns ``(f (k,), grad f (k, d))`` for the rows ``rows`` (indices into
    0..N-1) at the points U (k, d). ``lo``/``hi``: (d,) or (N, d) bounds (``lo == hi`` holds a
    variable). Options (defaults): ``max_iter`` (30) quasi-Newton iterations per row; with
    d <= ``dense_max`` (16) the metric is a dense damped-BFGS Hessian approximation per row, above
    it L-BFGS with ``memory`` (8) pairs; stopping tolerances ``ftol`` (1e-12, relative ascent),
    ``xtol`` (1e-9, step in box units), ``gtol`` (1e-10, projected gradient in box units relative to
    max(1, |f|)); ``init_step`` (0.25 box units: the first step without curvature information);
    ``warm``: the ``warm`` field of a previous result (rows selected as needed) to start from its
    curvature, NaN entries meaning none; ``max_backtracks`` (4) per line search; ``c1`` (1e-4,
    Armijo); ``l1 = (w, c)`` ((d,) or (N, d) each, w >= 0): the maximised objective is
    f(u) - sum_j w_j |u_j - c_j| where ``fg`` returns the smooth f only; the kinks at c are handled
    exactly in the manner of OWL-QN (Andrew & Gao 2007): pseudo-gradient, directions aligned with
    it, and trial points that do not cross a kink within one step (they stop on it).

    Options for objectives that are expensive per call but cheap per row (QSPD turns them on; off
    by default, so RSPD and Cheby keep the plain method): ``vertex`` evaluates, in the same call
    as each new iteration's first trial, the box vertex at the end of the projected
    steepest-ascent arc (every coordinate at the bound its gradient points to), and takes it when
    it satisfies the Armijo test and is better than the first trial; a row whose vertex lost once
    does not try it again (bang-bang maxima are then found in one iteration instead of one bound
    per iteration). ``segment`` likewise evaluates, when the box bends a first trial, the point
    where the step first meets a bound, so that bound is then held instead of being zig-zagged
    against. ``predicted_stop`` stops a row at a flat point instead of trying steps there: when
    its step promises less than ``ftol`` (relative) ascent to first order, or a rejected trial
    changed the objective by at most ``ftol`` (its rounding noise: a symbolic V sums large terms
    that cancel), or a backtracked step would promise less than ``ftol``; the result is then
    within ``ftol`` of what the plain method would reach. ``fg0 = (f, grad f)``: fg's values at
    U0 (inside the box), when the caller has them already (no first call; not counted in
    ``n_calls``).

    Rows are advanced asynchronously: every fg call evaluates each unfinished row at its pending
    trial point, whether that is the first trial of a new iteration or a backtracking trial, so
    the number of calls is the largest per-row count of trials, not a sum of per-iteration maxima.
    Floating-point warnings of trial points (a diverging prediction) are silenced: non-finite
    values count as -inf and are rejected by the line search.
    """
    with np.errstate(all="ignore"):
        return _maximize_box(fg, U0, lo, hi, **options)


def _maximize_box(fg, U0: np.ndarray, lo, hi, *, max_iter: int = 30, memory: int = 8, dense_max: int = 16,
                 ftol: float = 1e-12, xtol: float = 1e-9, gtol: float = 1e-10, init_step: float = 0.25,
                 warm: np.ndarray | None = None, max_backtracks: int = 4, c1: float = 1e-4,
                 l1: tuple[np.ndarray, np.ndarray] | None = None, vertex: bool = False,
                 segment: bool = False, predicted_stop: bool = False,
                 fg0: tuple[np.ndarray, np.ndarray] | None = None) -> BoxResult:
    U0 = np.atleast_2d(np.asarray(U0, dtype=np.float64))
    N, d = U0.shape
    shared_box = np.ndim(lo) <= 1 and np.ndim(hi) <= 1  # the same box for every row
    lo = np.broadcast_to(np.asarray(lo, dtype=np.float64), (N, d))
    hi = np.broadcast_to(np.asarray(hi, dtype=np.float64), (N, d))
    span = hi - lo
    fixed = ~(span > 0)
    any_fixed = bool(fixed.any())
    sp = np.where(fixed, 0.0, span)
    z = np.where(fixed, 0.0, _clip01((U0 - lo) / np.where(fixed, 1.0, span)))
    dense = d <= dense_max
    memory = max(1, int(memory))
    max_iter = max(1, int(max_iter))
    counters = [0, 0]
    if l1 is not None:
        w1 = np.broadcast_to(np.asarray(l1[0], dtype=np.float64), (N, d))
        c1k = np.broadcast_to(np.asarray(l1[1], dtype=np.float64), (N, d))
        kc = np.where(fixed, 0.0, w1 * sp)                                   # weights in box units
        kz = np.where(fixed, 0.0, (c1k - lo) / np.where(fixed, 1.0, span))  # kinks in box units
        if not (kc > 0).any():
            l1 = None

    def l1_term(zr, rows):
        return np.einsum("ij,ij->i", kc[rows], np.abs(zr - kz[rows])) if l1 is not None else 0.0

    def pseudo(zr, gr, rows):
        """The pseudo-gradient of phi = -f + L1 (OWL-QN); the gradient itself without L1."""
        if l1 is None:
            return gr
        c, k = kc[rows], kz[rows]
        off = gr + c * np.sign(zr - k)
        right, left = gr + c, gr - c
        at = np.where(right < 0, right, np.where(left > 0, left, 0.0))
        return np.where(zr == k, at, off)

    def orthant(zt_, zr, pr_, rows):
        """Trial points that would cross a kink stop on it."""
        if l1 is None:
            return zt_
        k = kz[rows]
        xi = np.where(zr == k, -np.sign(pr_), np.sign(zr - k))
        cross = (kc[rows] > 0) & (np.sign(zt_ - k) != xi) & (xi != 0)
        return np.where(cross, k, zt_)

    lo_1, sp_1 = (lo[0], sp[0]) if shared_box and N else (None, None)

    def ev(zr: np.ndarray, rows: np.ndarray, given=None):
        lr, sr_ = (lo_1, sp_1) if shared_box else (lo[rows], sp[rows])
        if given is None:
            f, g = fg(lr + zr * sr_, rows)
            counters[0] += 1
            counters[1] += len(rows)
        else:
            f, g = given
        f = np.asarray(f, dtype=np.float64).reshape(len(rows))
        gz = np.asarray(g, dtype=np.float64).reshape(len(rows), d) * sr_
        phi = np.where(np.isfinite(f), -f + l1_term(zr, rows), np.inf)
        gz = np.where(np.isfinite(gz), -gz, 0.0)
        return phi, gz

    phi, g = ev(z, np.arange(N), fg0)
    if dense:
        eye = np.eye(d)
        if warm is not None and np.shape(warm) == (N, d, d):
            B = np.array(warm, dtype=np.float64)
        else:
            B = np.full((N, d, d), np.nan)
        fresh = ~np.isfinite(B).all(axis=(1, 2))
    else:
        S = np.zeros((N, memory, d))
        Y = np.zeros((N, memory, d))
        npairs = np.zeros(N, dtype=np.int64)
        gam = np.full(N, np.nan)
        if warm is not None and np.shape(warm) == (N,):
            gam[:] = warm
    iters = np.zeros(N, dtype=np.int64)

    def proj_grad(zr, gr):
        return np.maximum.reduce(np.abs(zr - _clip01(zr - gr)), axis=1)

    if d == 0:
        return BoxResult(u=lo + z * sp, f=-phi, iterations=iters, warm=B if dense else gam,
                         n_calls=counters[0], n_rows=counters[1])
    pgr = pseudo(z, g, np.arange(N))
    pg = proj_grad(z, pgr)
    active = np.isfinite(phi) & (pg > gtol * np.maximum(1.0, np.abs(phi)))
    zt = z.copy()
    dvec = np.zeros((N, d))
    gd = np.zeros(N)
    alpha = np.ones(N)
    nbt = np.zeros(N, dtype=np.int64)
    radius = np.ones(N)  # step-length cap (box units, inf-norm) of the first trial of an iteration
    # side trials, evaluated in the same call as a new iteration's first trial (see the options)
    vertex = bool(vertex) and l1 is None
    segment = bool(segment) and l1 is None
    if vertex:
        vtx_on = ~fixed.all(axis=1)
        has_v = np.zeros(N, dtype=bool)
        zv = np.zeros((N, d))
    if segment:
        has_s = np.zeros(N, dtype=bool)
        zs = np.zeros((N, d))

    def new_direction(rows: np.ndarray) -> None:
        """Direction, first trial point (step 1) for these rows from their current point."""
        zr, gr = z[rows], pgr[rows]
        eps = np.minimum(1e-3, pg[rows])[:, None]
        held = ((zr <= eps) & (gr > 0)) | ((zr >= 1.0 - eps) & (gr < 0))
        free = ~(held | fixed[rows]) if any_fixed else ~held
        all_free = free.all()
        q = gr if all_free else np.where(free, gr, 0.0)
        fallback = init_step / np.maximum(np.abs(q).max(axis=1), 1e-300)  # init_step box units
        if dense:
            fr = fresh[rows]
            if fr.any():
                B[rows[fr]] = eye / fallback[fr, None, None]
            Br = B[rows]
            Bm = Br if all_free else np.where(free[:, :, None] & free[:, None, :], Br, eye)
            if d == 1:
                dv = -q / Bm[:, :, 0]
            else:
                try:
                    dv = -np.linalg.solve(Bm, q[:, :, None])[:, :, 0]
                except np.linalg.LinAlgError:
                    dv = np.full_like(q, np.nan)
            if not all_free:
                dv = np.where(free, dv, 0.0)
            gdr = _dot(gr, dv)
            bad = ~(gdr < 0)
            if bad.any():  # numerically indefinite: scaled steepest descent, fresh metric
                dv[bad] = -fallback[bad, None] * q[bad]
                gdr[bad] = _dot(gr[bad], dv[bad])
                B[rows[bad]] = np.nan
                fresh[rows[bad]] = True
        else:
            npr = npairs[rows]
            k = int(min(npr.max(), memory))
            scale = gam[rows].copy()
            if k:
                j = np.arange(k)
                slots = (npr[:, None] - 1 - j[None, :]) % memory  # newest first
                valid = (j[None, :] < npr[:, None])[:, :, None] & free[:, None, :]
                Sm = S[rows[:, None], slots] * valid
                Ym = Y[rows[:, None], slots] * valid
                sy = np.einsum("nkd,nkd->nk", Sm, Ym)
                yy = np.einsum("nkd,nkd->nk", Ym, Ym)
                ok = sy > 1e-12 * np.sqrt(np.einsum("nkd,nkd->nk", Sm, Sm) * yy)
                rho = np.where(ok, 1.0 / np.where(ok, sy, 1.0), 0.0)
                first = np.argmax(ok, axis=1)  # newest valid pair
                has = ok.any(axis=1)
                i = np.arange(rows.size)
                scale = np.where(has, sy[i, first] / np.where(has, yy[i, first], 1.0), scale)
            scale = np.where(np.isfinite(scale) & (scale > 0), scale, fallback)
            alphas = []
            for jj in range(k):
                a = rho[:, jj] * _dot(Sm[:, jj], q)
                q = q - a[:, None] * Ym[:, jj]
                alphas.append(a)
            r = scale[:, None] * q
            for jj in reversed(range(k)):
                b = rho[:, jj] * _dot(Ym[:, jj], r)
                r = r + Sm[:, jj] * (alphas[jj] - b)[:, None]
            dv = np.where(free, -r, 0.0)
            gdr = _dot(gr, dv)
            bad = ~(gdr < 0)
            if bad.any():
                dv[bad] = -scale[bad, None] * np.where(free[bad], gr[bad], 0.0)
                gdr[bad] = _dot(gr[bad], dv[bad])
        if l1 is not None:  # OWL-QN: keep only the components that descend along -pseudo-gradient
            keep = dv * gr < 0
            dv = np.where(keep, dv, 0.0)
            gdr = _dot(gr, dv)
        dvec[rows] = dv
        gd[rows] = gdr
        if predicted_stop:  # the full step's first-order ascent is below ftol: converged
            flat = -gdr <= ftol * np.maximum(1.0, np.abs(phi[rows]))
            if flat.any():
                active[rows[flat]] = False
        ar = np.minimum(1.0, radius[rows] / np.maximum(np.abs(dv).max(axis=1), 1e-300))
        alpha[rows] = ar
        nbt[rows] = 0
        ztr = orthant(_clip01(zr + ar[:, None] * dv), zr, gr, rows)
        zt[rows] = ztr
        if vertex:
            zvr = np.where(gr < 0, 1.0, np.where(gr > 0, 0.0, zr))
            if any_fixed:
                zvr = np.where(fixed[rows], zr, zvr)
            zv[rows] = zvr
            has_v[rows] = vtx_on[rows] & (zvr != ztr).any(axis=1)
        if segment:  # the first breakpoint of the arc, if the first trial is bent by the box
            room = np.where(dv > 0, 1.0 - zr, np.where(dv < 0, zr, 0.0))
            brk = np.where(room > 0, room / np.maximum(np.abs(dv), 1e-300), np.inf).min(axis=1)
            cut = brk < ar
            zs[rows] = np.where(cut[:, None], _clip01(zr + np.minimum(brk, ar)[:, None] * dv), zr)
            has_s[rows] = cut & (zs[rows] != zr).any(axis=1)

    def update_metric(rows: np.ndarray, s: np.ndarray, y: np.ndarray) -> None:
        if dense:
            sy = _dot(s, y)
            # Nocedal & Wright (6.20): scale the first metric from the first pair
            fr = fresh[rows] & (sy > 0)
            if fr.any():
                Ba = np.where(fr[:, None, None], eye * (_dot(y, y) / np.where(fr, sy, 1.0))[:, None, None], B[rows])
            else:
                Ba = B[rows]
            fresh[rows] = False
            Bs = (Ba @ s[:, :, None])[:, :, 0]
            sBs = _dot(s, Bs)
            th = np.where(sy >= 0.2 * sBs, 1.0, 0.8 * sBs / np.where(sBs - sy > 0, sBs - sy, 1.0))
            rr = th[:, None] * y + (1.0 - th)[:, None] * Bs  # Powell-damped y
            sr = _dot(s, rr)
            upd = (sBs > 1e-300) & (sr > 1e-300)
            a_r = np.where(upd, 1.0 / np.where(upd, sr, 1.0), 0.0)
            a_b = np.where(upd, 1.0 / np.where(upd, sBs, 1.0), 0.0)
            B[rows] = Ba + (rr[:, :, None] * (rr * a_r[:, None])[:, None, :]
                            - Bs[:, :, None] * (Bs * a_b[:, None])[:, None, :])
        else:
            sl = npairs[rows] % memory
            S[rows, sl] = s
            Y[rows, sl] = y
            npairs[rows] += 1
            sy, yy = _dot(s, y), _dot(y, y)
            good = (sy > 0) & (yy > 0)
            gam[rows[good]] = sy[good] / yy[good]

    if active.any():
        new_direction(np.flatnonzero(active))
    while True:
        rows = np.flatnonzero(active)
        if rows.size == 0:
            break
        first = rows[nbt[rows] == 0] if vertex or segment else rows[:0]
        vr = first[has_v[first]] if vertex else rows[:0]
        sr = first[has_s[first]] if segment else rows[:0]
        if vr.size or sr.size:  # side trials ride along in the same call
            pa, ga = ev(np.concatenate([zt[rows], zv[vr] if vertex else zt[:0], zs[sr] if segment else zt[:0]]),
                        np.concatenate([rows, vr, sr]))
            k0 = rows.size
            pt, gt = pa[:k0], ga[:k0]
            for side, k1, is_vertex in ((vr, k0 + vr.size, True), (sr, k0 + vr.size + sr.size, False)):
                if not side.size:
                    continue
                zside = zv if is_vertex else zs
                ps, gs = pa[k1 - side.size:k1], ga[k1 - side.size:k1]
                pos = np.searchsorted(rows, side)
                base = phi[side]
                cur = pt[pos]
                cur_ok = np.isfinite(cur) & (cur <= base + c1 * np.minimum(_dot(pgr[side], zt[side] - z[side]), 0.0))
                ok_s = np.isfinite(ps) & (ps <= base + c1 * np.minimum(_dot(pgr[side], zside[side] - z[side]), 0.0))
                win = ok_s & (~cur_ok | (ps < cur))
                if is_vertex:  # a vertex that lost once is not tried again for this row
                    vtx_on[side[~win]] = False
                zt[side[win]] = zside[side[win]]
                pt[pos[win]], gt[pos[win]] = ps[win], gs[win]
            if vertex:
                has_v[vr] = False
            if segment:
                has_s[sr] = False
        else:
            pt, gt = ev(zt[rows], rows)
        dec = np.minimum(_dot(pgr[rows], zt[rows] - z[rows]), 0.0)
        ok = np.isfinite(pt) & (pt <= phi[rows] + c1 * dec)  # Armijo on the projection arc
        acc, rej = rows[ok], rows[~ok]
        if acc.size:
            za, ga_ = zt[acc], gt[ok]
            s = za - z[acc]
            y = ga_ - g[acc]
            update_metric(acc, s, y)
            # the step-length cap: doubles after a first-trial success, else the step that worked
            step = np.abs(s).max(axis=1)
            radius[acc] = np.minimum(1.0, np.where(nbt[acc] == 0, np.maximum(radius[acc], 2.0 * step), step))
            p_old, p_new = phi[acc], pt[ok]
            z[acc], phi[acc], g[acc] = za, p_new, ga_
            it_a = iters[acc] + 1
            iters[acc] = it_a
            pga = pseudo(za, ga_, acc)
            pgr[acc] = pga
            pg_a = proj_grad(za, pga)
            pg[acc] = pg_a
            done = (p_old - p_new) <= ftol * np.maximum(1.0, np.maximum(np.abs(p_old), np.abs(p_new)))
            done |= step <= xtol
            done |= pg_a <= gtol * np.maximum(1.0, np.abs(p_new))
            done |= it_a >= max_iter
            active[acc[done]] = False
            if (~done).any():
                new_direction(acc[~done])
        if rej.size:  # backtrack by safeguarded quadratic interpolation, or stall
            nbt[rej] += 1
            stall = nbt[rej] > max_backtracks
            if predicted_stop:  # flat: the rejected trial changed phi by at most ftol (rounding noise)
                stall |= np.abs(pt[~ok] - phi[rej]) <= ftol * np.maximum(1.0, np.abs(phi[rej]))
            active[rej[stall]] = False
            rr = rej[~stall]
            if rr.size:
                pf = pt[~ok][~stall]
                a0 = alpha[rr]
                den = 2.0 * (pf - phi[rr] - gd[rr] * a0)
                a_int = -gd[rr] * a0 * a0 / den
                a_int = np.where(np.isfinite(a_int) & (den > 0), a_int, 0.1 * a0)
                alpha[rr] = np.minimum(np.maximum(a_int, 0.1 * a0), 0.5 * a0)
                if predicted_stop:  # the shorter trial promises less than ftol ascent: stop here
                    flat = -gd[rr] * alpha[rr] <= ftol * np.maximum(1.0, np.abs(phi[rr]))
                    active[rr[flat]] = False
                    rr = rr[~flat]
                zt[rr] = orthant(_clip01(z[rr] + alpha[rr, None] * dvec[rr]), z[rr], pgr[rr], rr)
    return BoxResult(u=lo + z * sp, f=-phi, iterations=iters, warm=B if dense else gam,
                     n_calls=counters[0], n_rows=counters[1])


# --------------------------------------------------------------------------------------------------
# coarse start designs
# --------------------------------------------------------------------------------------------------
COARSE_DESIGNS = ("axes", "full")


def coarse_actions(lo, hi, points: int, design: str = "axes") -> np.ndarray:
    """Coarse candidate actions (P, m): see the module docstring (``"axes"``: linear in m)."""
    lo, hi = np.asarray(lo, dtype=np.float64), np.asarray(hi, dtype=np.float64)
    m = lo.size
    centre = 0.5 * (lo + hi)
    # p levels with both bounds included; a single level is the centre (np.linspace would give
    # the lower bound)
    levels = [np.unique(np.linspace(lo[j], hi[j], int(points))) if points > 1 else centre[j:j + 1]
              for j in range(m)]
    if design == "full":
        return bellman.action_product(levels)
    rows = [centre]
    for j in range(m):
        for v in levels[j]:
            if v != centre[j]:
                c = centre.copy()
                c[j] = v
                rows.append(c)
    return np.array(rows)


# --------------------------------------------------------------------------------------------------
# the deriver
# --------------------------------------------------------------------------------------------------
#: with an affine prediction and at most this many coarse actions, the coarse evaluation includes
#: the gradients (and the previous actions), i.e. the optimiser's first call
MERGE_MAX_COARSE = 32


@dataclass
class QSPDConfig:
    #: the prediction model f^s: "euler" (thesis 2.2.5: forward Euler of the symbolic dynamics) or
    #: "rk4" (the exact step of the true transition; beyond the thesis)
    model: str = "euler"
    #: discount factor of R^s; experiments set it equal to the learner's gamma
    gamma: float = 0.9999
    #: coarse start levels per action dimension (both bounds included)
    coarse_points: int = 3
    #: "axes" (centre + per-dimension levels: 1 + m (p - 1) points, linear in m) or "full" (p^m)
    coarse_design: str = "axes"
    #: refuse a coarse design with more points than this
    max_coarse: int = 10_000
    #: optimise from the previous action of the same episode too
    warm_start: bool = True
    #: quasi-Newton iterations per decision (upper bound)
    max_iter: int = 40
    #: L-BFGS memory (pairs)
    memory: int = 8
    #: stop when the relative ascent of an iteration is below this
    ftol: float = 1e-9
    #: stop when a step is below this (in units of the action range)
    xtol: float = 1e-7
    #: stop when the projected gradient (box units) is below gtol * max(1, |R|)
    gtol: float = 1e-8
    #: treat the kink of an ``abs`` reward's action term -w |u - u_des| exactly (OWL-QN style
    #: pseudo-gradient and kink-stopping steps) instead of through its subgradient sign(0) = 0
    exact_kinks: bool = True
    #: evaluate, beside each new iteration's first trial, the vertex at the end of the projected
    #: steepest-ascent arc (in the same batched call), until it loses once per row
    vertex_trials: bool = True
    #: stop a row when its quasi-Newton step promises less than ftol (relative) ascent to first
    #: order, instead of trying it: near the maximum the objective's rounding noise (V sums large
    #: terms that cancel) makes such trials fail the Armijo test and backtrack until they stall
    predicted_stop: bool = True
    #: evaluate, beside a new iteration's first trial when the box bends it, the point where the
    #: step first meets a bound (so that the bound is then held instead of zig-zagged against)
    segment_trials: bool = True
    #: not used by this deriver: accepted so that the Table 2.1 bench presets, which set the
    #: refined grid of the grid deriver, compose with every deriver
    grid_points: list[int] = field(default_factory=list)

    def __post_init__(self) -> None:
        check_gamma(self.gamma)
        check_method(self.model)
        if isinstance(self.coarse_points, bool) or int(self.coarse_points) != self.coarse_points or self.coarse_points < 1:
            raise ConfigError(f"coarse_points = {self.coarse_points} is invalid: must be an integer >= 1")
        self.coarse_points = int(self.coarse_points)
        if self.coarse_design not in COARSE_DESIGNS:
            raise ConfigError(f"coarse_design = {self.coarse_design!r} is invalid: must be one of "
                              f"{', '.join(repr(c) for c in COARSE_DESIGNS)}")
        for name in ("max_coarse", "max_iter", "memory"):
            v = getattr(self, name)
            if isinstance(v, bool) or int(v) != v or v < 1:
                raise ConfigError(f"{name} = {v} is invalid: must be an integer >= 1")
        for name in ("ftol", "xtol", "gtol"):
            v = getattr(self, name)
            if not (np.isfinite(v) and v >= 0):
                raise ConfigError(f"{name} = {v} is invalid: must be a finite number >= 0")


def rhs_value_and_grad(ms: ModelStep, model, gamma: float, X: np.ndarray, U: np.ndarray):
    """R^s(x, u) (B,) and dR^s/du (B, m) for state/action pairs X (B, n), U (B, m)."""
    xn, _, Ju = ms.step_jac(X, U)
    r, _, drdu, drdxn = ms.reward_gradients(X, U, xn)
    v, gv = value_and_grad(model, xn)
    lam = drdxn + gamma * gv
    return r + gamma * v, drdu + np.einsum("bi,bij->bj", lam, Ju)


def rhs_value(ms: ModelStep, model, gamma: float, X: np.ndarray, U: np.ndarray) -> np.ndarray:
    """R^s(x, u) (B,) for pairs X (B, n), U (B, m)."""
    xn = ms.step(X, U)
    return ms.reward(X, U, xn) + gamma * np.asarray(model.value(xn), dtype=np.float64).reshape(-1)


class DecisionObjective:
    """R^s and dR^s/du for one decision on the states X (K, n): ``values(C)`` at the actions C
    (P, m) for every state (K, P), ``fg(U, k)`` at the pairs (X[k], U) with gradients.

    The same functions as :func:`rhs_value` / :func:`rhs_value_and_grad`, made cheap for the many
    small batched calls of an action search: when the prediction is affine in u
    (:attr:`ModelStep.affine`: forward Euler of control-affine dynamics) x' = c + J u with c and
    J computed once per state, so a trial point costs a small matrix product instead of an
    evaluation of F and its Jacobian; a reward of the current state only
    (:attr:`ModelStep.reward_state_only`) is computed once per state; and V's value and gradient
    come from one call (``value_and_grad``). Equal to the general path up to rounding.
    """

    def __init__(self, ms: ModelStep, model, gamma: float, X: np.ndarray):
        self.ms, self.model, self.gamma = ms, model, float(gamma)
        self.X = X
        self.affine = ms.affine
        if self.affine:
            self.c, self.J = ms.affine_parts(X)
        self.r0 = None
        if ms.reward_state_only:  # rho(x) only: any U and x' give the same value
            self.r0 = ms.reward(X, np.zeros((len(X), ms.m)), X)

    def values(self, C: np.ndarray) -> np.ndarray:
        """R^s at every (state, action) pair (K, P)."""
        K, P = len(self.X), len(C)
        if not self.affine:
            return rhs_value(self.ms, self.model, self.gamma, np.repeat(self.X, P, axis=0),
                             np.tile(C, (K, 1))).reshape(K, P)
        xn = (self.c[:, None, :] + np.einsum("kij,pj->kpi", self.J, C)).reshape(K * P, -1)
        self.ms._wrap(xn)
        v = np.asarray(self.model.value(xn), dtype=np.float64).reshape(K, P)
        if self.r0 is not None:
            r = self.r0[:, None]
        else:
            r = self.ms.reward(np.repeat(self.X, P, axis=0), np.tile(C, (K, 1)), xn).reshape(K, P)
        return r + self.gamma * v

    def fg(self, U: np.ndarray, k: np.ndarray):
        """(R^s (B,), dR^s/du (B, m)) at the pairs (X[k], U)."""
        if not self.affine:
            return rhs_value_and_grad(self.ms, self.model, self.gamma, self.X[k], U)
        J = self.J[k]
        xn = self.c[k] + np.einsum("bij,bj->bi", J, U)
        self.ms._wrap(xn)
        v, gv = value_and_grad(self.model, xn)
        if self.r0 is not None:
            return self.r0[k] + self.gamma * v, np.einsum("bi,bij->bj", self.gamma * gv, J)
        r, _, drdu, drdxn = self.ms.reward_gradients(self.X[k], U, xn)
        return r + self.gamma * v, drdu + np.einsum("bi,bij->bj", drdxn + self.gamma * gv, J)


@register("deriver", "qspd", config=QSPDConfig)
class QSPDDeriver(Deriver):
    requires = frozenset({"value", "grad"})

    def __init__(self, config: QSPDConfig):
        super().__init__(config)
        self.ms: ModelStep | None = None
        self.coarse: np.ndarray | None = None
        self._prev: np.ndarray | None = None   # (K, m) previous actions per row
        self._warm: np.ndarray | None = None   # per-row curvature carried over (BoxResult.warm)
        self.last_info: dict = {}

    def check_env(self, env) -> None:
        """Refuse an env without a symbolic model or a too large coarse design, before learning."""
        require_symbolic(env, "deriver=qspd")
        c = self.config
        if c.coarse_design == "full":
            size = c.coarse_points ** env.n_actions
            if size > c.max_coarse:
                raise ConfigError(f"deriver=qspd: coarse_design = 'full' with coarse_points = {c.coarse_points} "
                                  f"gives {size} coarse actions for {env.n_actions} action dimensions, more than "
                                  f"max_coarse = {c.max_coarse}; use coarse_design = 'axes'")

    def bind(self, env, model) -> None:
        super().bind(env, model)
        self.check_env(env)
        self.ms = ModelStep(env, self.config.model)
        self.lo = np.asarray(env.action_low, dtype=np.float64)
        self.hi = np.asarray(env.action_high, dtype=np.float64)
        self.coarse = coarse_actions(self.lo, self.hi, self.config.coarse_points, self.config.coarse_design)
        self._prev = self._warm = None
        # setup, not derivation time: compile the V model's and the prediction's functions now
        # (lambdify on first use) by one evaluation at the goal state
        x = np.asarray(getattr(env, "goal", np.zeros(env.n_states)), dtype=np.float64).reshape(1, -1)
        if x.shape == (1, env.n_states):
            with np.errstate(all="ignore"):
                obj = DecisionObjective(self.ms, model, self.config.gamma, x)
                obj.values(self.coarse[:1])
                obj.fg(self.coarse[:1], np.zeros(1, dtype=np.int64))

    def reset(self, x0: np.ndarray) -> None:
        self._prev = None
        self._warm = None

    def objective(self, X: np.ndarray, U: np.ndarray):
        """(R^s (B,), dR^s/du (B, m)) at pairs X (B, n), U (B, m)."""
        return rhs_value_and_grad(self.ms, self.model, self.config.gamma, np.atleast_2d(X), np.atleast_2d(U))

    def act(self, x: np.ndarray) -> np.ndarray:
        x = np.asarray(x, dtype=np.float64)
        single = x.ndim == 1
        X = x.reshape(-1, self.env.n_states)
        K, m = X.shape[0], self.env.n_actions
        c = self.config
        C = self.coarse
        P = C.shape[0]
        obj = DecisionObjective(self.ms, self.model, c.gamma, X)
        prev = self._prev if (c.warm_start and self._prev is not None and self._prev.shape == (K, m)) else None
        l1 = self.ms.action_l1() if c.exact_kinks else None
        # coarse values: one batched evaluation of all K x P pairs; when gradients are cheap (the
        # affine prediction) and P small, with gradients and at the previous actions too, so
        # that the optimiser's first call is already done
        merge = obj.affine and P <= MERGE_MAX_COARSE
        with np.errstate(all="ignore"):
            if merge:
                kk, UU = np.repeat(np.arange(K), P), np.tile(C, (K, 1))
                if prev is not None:
                    kk, UU = np.concatenate([kk, np.arange(K)]), np.concatenate([UU, prev])
                fa, ga = obj.fg(UU, kk)
                G = fa[:K * P].reshape(K, P)
            else:
                G = obj.values(C)
        G = np.where(np.isnan(G), -np.inf, G)
        order = np.argsort(-G, axis=1, kind="stable")
        starts, at = [C[order[:, 0]]], [np.arange(K) * P + order[:, 0]]
        if prev is not None:
            starts.append(prev)
            at.append(K * P + np.arange(K))
        elif P > 1:
            starts.append(C[order[:, 1]])
            at.append(np.arange(K) * P + order[:, 1])
        S = len(starts)
        U0 = np.concatenate(starts, axis=0)  # start-major: row s * K + k
        state_of_row = np.tile(np.arange(K), S)
        warm = None
        if self._warm is not None and len(self._warm) == K:
            warm = np.concatenate([self._warm] * S, axis=0)

        def smooth(f, g, U):
            if l1 is not None:  # the smooth part: add the kink term back (maximize_box subtracts it)
                f = f + np.abs(U - l1[1]) @ l1[0]
                g = g + l1[0] * np.sign(U - l1[1])
            return f, g

        def fg(U, rows):
            f, g = obj.fg(U, state_of_row[rows])
            return smooth(f, g, U)

        fg0 = None
        if merge:
            ia = np.concatenate(at)
            fg0 = smooth(fa[ia], ga[ia], U0)
        res = maximize_box(fg, U0, self.lo, self.hi, max_iter=c.max_iter, memory=c.memory, ftol=c.ftol,
                           xtol=c.xtol, gtol=c.gtol, warm=warm, l1=l1, vertex=c.vertex_trials,
                           segment=c.segment_trials, predicted_stop=c.predicted_stop, fg0=fg0)
        F = res.f.reshape(S, K)
        F = np.where(np.isnan(F), -np.inf, F)
        best = np.argmax(F, axis=0)  # ties: the first start (the coarse best)
        idx = best * K + np.arange(K)
        u = res.u[idx]
        self._prev = u.copy()
        self._warm = res.warm[idx]
        self.last_info = {"value": F[best, np.arange(K)], "iterations": res.iterations.reshape(S, K),
                          "n_calls": res.n_calls + int(merge), "n_rows": res.n_rows + (len(UU) if merge else 0),
                          "starts": S}
        return u[0] if single else u
