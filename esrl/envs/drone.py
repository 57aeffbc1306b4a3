"""Drone strike: a 12-D quadcopter (thesis Appendix A.4, read with Beard & McLain).

State [x, y, z, phi, theta, psi, u, v, w, p, q, r], action [T, l, m, n] (thrust, roll, pitch
and yaw moments). The equations (A.7) of the thesis, with the ERRATA corrections:

    [x', y', z_ned'] = R_b^i [u, v, w]
    [phi', theta', psi'] = [[1, s(phi) t(theta), c(phi) t(theta)],
                            [0, c(phi),          -s(phi)         ],
                            [0, s(phi)/c(theta), c(phi)/c(theta) ]] [p, q, r]
    [u', v', w'] = [0, 0, -T/m] + R_i^b [0, 0, g] + [r v - q w, p w - r u, q u - p v]
    p' = (Iyy - Izz)/Ixx q r + l/Ixx
    q' = (Izz - Ixx)/Iyy p r + m/Iyy      (the thesis prints a wrong middle term)
    r' = (Ixx - Iyy)/Izz p q + n/Izz

    R_b^i = [[c(th)c(ps), s(ph)s(th)c(ps) - c(ph)s(ps), c(ph)s(th)c(ps) + s(ph)s(ps)],
             [c(th)s(ps), s(ph)s(th)s(ps) + c(ph)c(ps), c(ph)s(th)s(ps) - s(ph)c(ps)],
             [-s(th),     s(ph)c(th),                   c(ph)c(th)                  ]]
    (row 1/2, col 3: the thesis prints psi for phi.)

z up (deviation, documented): (A.7) is written in the NED convention (body and inertial z
axes point down, thrust along -z_body), while Table A.3 and the goal [1, 1, 0] treat z as height
above the ground in [0, 2]. This env keeps every NED equation above unchanged (so R, the body
velocities u, v, w with w positive *down* in the body frame, and the Euler angles keep their
Beard & McLain meaning) and exposes only the inertial vertical coordinate as height:
z = -z_ned, i.e. z' = -(third row of R_b^i [u, v, w]). Then, level (phi = theta = 0):
z'' = -w' = T/m - g, so zero thrust falls with z'' = -g and T = m g hovers. The x and y axes
are the NED north and east axes unchanged.

Mass: missing from Table A.3; m = 0.34 kg matches the thrust bounds [-m g, 1.5 m g] (ERRATA).

Crash: once z <= 0 the drone has hit the ground and its state no longer changes
(``frozen``; ``post_step`` returns frozen states unchanged).
"""
from __future__ import annotations

import math
import threading
from dataclasses import dataclass, field

import numpy as np

from esrl.envs.base import Env, EnvConfig, check_nonnegative, check_positive
from esrl.envs.rewards import RewardConfig
from esrl.registry import register


@dataclass
class DroneConfig(EnvConfig):
    name: str = "drone"  # the plugin name (declared here so the config class is picklable)
    dt: float = 0.01  # Table 5.6
    m: float = 0.34  # mass [kg] (ERRATA: missing in Table A.3, from the thrust bounds)
    g: float = 9.81
    Ixx: float = 321862.60e-9  # [kg m^2]
    Iyy: float = 305825.42e-9
    Izz: float = 576255.87e-9
    # (5.11): pseudo-Huber on every state (position weights 1e3) and action, u_des = 0.
    reward: RewardConfig = field(default_factory=lambda: RewardConfig(
        name="pseudo_huber", on="state", q=[1e3, 1e3, 1e3] + [1.0] * 9, r=[1.0] * 4))

    def __post_init__(self) -> None:
        super().__post_init__()
        check_positive(self, "m", "Ixx", "Iyy", "Izz")
        check_nonnegative(self, "g")


@register("env", "drone", config=DroneConfig)
class Drone(Env):
    Config = DroneConfig
    state_names = ("x", "y", "z", "phi", "theta", "psi", "u", "v", "w", "p", "q", "r")
    action_names = ("T", "l", "m", "n")
    wrap_dims = ()  # Euler angles stay within +-1.5 rad (Table A.3); theta = +-pi/2 is singular.
    position_dims = (0, 1, 2)
    # Success is the strike: the last 25 steps' *position* within the 5 % band around [1, 1, 0].
    # The benchmark's goal (5.4.2) is to "hit the desired point [1, 1, 0] in a kamikaze way" with
    # "only one hit to the ground allowed"; aligning the angles and dropping the velocity to zero
    # are "desirable" (the reward's business). After the hit the state is frozen, velocities
    # included (ERRATA), so a full-state test would judge the frozen impact velocity of a drone
    # lying on the ground. A reading of the text, beyond the ERRATA: eval.success_dims=[0,1,...,11]
    # gives the full-state test (docs/benchmarks.md, session 7, reports both).
    success_dims = (0, 1, 2)
    default_state_low = (-2.0, -2.0, 0.0, -1.5, -1.5, -1.5, -2.0, -2.0, -2.0, -1.3, -1.3, -1.3)
    default_state_high = (2.0, 2.0, 2.0, 1.5, 1.5, 1.5, 2.0, 2.0, 2.0, 1.3, 1.3, 1.3)
    default_action_low = (-3.3354, -0.408, -0.408, -0.408)
    default_action_high = (5.0031, 0.408, 0.408, 0.408)
    default_goal = (1.0, 1.0, 0.0) + (0.0,) * 9

    def __init__(self, config: DroneConfig):
        super().__init__(config)
        c = config
        self._kp = (c.Iyy - c.Izz) / c.Ixx
        self._kq = (c.Izz - c.Ixx) / c.Iyy
        self._kr = (c.Ixx - c.Iyy) / c.Izz

    # --- numeric dynamics ------------------------------------------------------------------------
    # The hot path of env.step (10,000 states in < 5 ms, benchmarks/bench_env_step.py). Here a
    # numpy call costs ~1 us, a pass over a row of floats ~0.4 ns per element, libm sin/cos
    # ~11 ns per element, and arrays beyond the 512 KiB L2 cache run at memory speed. So:
    # * RK4 runs on transposed (12, chunk) rows, the batch cut in cache-sized chunks, with
    #   preallocated work arrays and the action terms (T/m, l/Ixx, ...) computed once per step;
    # * F needs ~50 numpy calls, each on contiguous rows, results written in place;
    # * the four stages go into one (4, 12, chunk) array: h/6 (k1 + 2 k2 + 2 k3 + k4) is one
    #   BLAS pass; a stage state is formed only for the rows F reads (velocities and rates);
    # * sin/cos come from libm only at the first stage: stage k's angles are a + d with a small
    #   offset d = c h k_{k-1}, and sin(a + d) = sin a cos d + cos a sin d (and cos), with
    #   sin d from its Taylor series (truncation error < 1e-17) and cos d = sqrt(1 - sin^2 d);
    #   the few entries with offsets |d| > 0.5 use libm.
    CHUNK = 5000
    _TAYLOR_MAX = 0.5

    def _input_terms(self, ut):
        """Action terms, constant over a step: [T/m, l/Ixx, m/Iyy, n/Izz] (4, B)."""
        c = self.config
        scale = np.array([[1.0 / c.m], [1.0 / c.Ixx], [1.0 / c.Iyy], [1.0 / c.Izz]])
        return ut * scale

    def dynamics_t(self, xt, ut):
        xt = np.ascontiguousarray(xt, dtype=np.float64)
        ut = np.asarray(ut, dtype=np.float64)
        squeeze = xt.ndim == 1
        if squeeze:
            xt, ut = xt[:, None], ut[:, None]
        wk = _DroneWork(xt.shape[1], self)
        np.sin(xt[3:6], out=wk.base[0])
        np.cos(xt[3:6], out=wk.base[1])
        out = np.empty(xt.shape)
        self._f_core(xt, wk.base, self._input_terms(ut), out, wk)
        return out[:, 0] if squeeze else out

    def _f_core(self, x, trig, us, out, wk):
        """F (12, B) into ``out``. Reads rows 6-11 of x (velocities, rates) only;
        trig (2, 3, B) = [sin, cos] of (phi, theta, psi); us = ``_input_terms``."""
        mul = np.multiply
        g = self.config.g
        u, v, w = x[6], x[7], x[8]
        p, q, r = x[9], x[10], x[11]
        (sph, sth, sps), (cph, cth, cps) = trig
        t, S, A, Bv, G, t3 = wk.t, wk.S, wk.A, wk.Bv, wk.G, wk.t3
        # S = s(ph) v + c(ph) w;  A = c(th) u + s(th) S;  Bv = s(ph) w - c(ph) v
        mul(sph, v, out=S)
        mul(cph, w, out=t)
        S += t
        mul(cth, u, out=A)
        mul(sth, S, out=t)
        A += t
        mul(sph, w, out=Bv)
        mul(cph, v, out=t)
        Bv -= t
        # x' = c(ps) A + s(ps) Bv ; y' = s(ps) A - c(ps) Bv   (rows 1, 2 of R_b^i [u, v, w])
        o = out[0]
        mul(cps, A, out=o)
        mul(sps, Bv, out=t)
        o += t
        o = out[1]
        mul(sps, A, out=o)
        mul(cps, Bv, out=t)
        o -= t
        # z' (height, up) = -(row 3 of R_b^i [u, v, w]) = s(th) u - c(th) S
        o = out[2]
        mul(sth, u, out=o)
        mul(cth, S, out=t)
        o -= t
        # Euler angle rates: G = s(ph) q + c(ph) r; psi' = G / c(th); phi' = p + s(th) psi';
        # theta' = c(ph) q - s(ph) r.
        mul(sph, q, out=G)
        mul(cph, r, out=t)
        G += t
        np.divide(G, cth, out=out[5])
        o = out[3]
        mul(sth, out[5], out=o)
        o += p
        o = out[4]
        mul(cph, q, out=o)
        mul(sph, r, out=t)
        o -= t
        # Body accelerations: [r v - q w, p w - r u, q u - p v]
        #                     + g [-s(th), s(ph) c(th), c(ph) c(th)] - [0, 0, T/m].
        o = out[6]
        mul(r, v, out=o)
        mul(q, w, out=t)
        o -= t
        mul(sth, g, out=t)
        o -= t
        o = out[7]
        mul(p, w, out=o)
        mul(r, u, out=t)
        o -= t
        o = out[8]
        mul(q, u, out=o)
        mul(p, v, out=t)
        o -= t
        o -= us[0]
        mul(cth, g, out=t)
        mul(trig[:, 0], t, out=t3[:2])  # g c(th) [s(ph), c(ph)]
        out[7:9] += t3[:2]
        # Angular rates (ERRATA-corrected): K (q r, p r, p q) + (l/Ixx, m/Iyy, n/Izz).
        mul(q, r, out=t3[0])
        mul(p, r, out=t3[1])
        mul(p, q, out=t3[2])
        t3 *= wk.KCOL
        np.add(t3, us[1:4], out=out[9:12])

    def _shift_trig(self, base, ang, d, trig, buf):
        """trig = [sin, cos] of (ang + d) from base = [sin, cos] of ang; False: use libm instead.

        sin(a + d) = sin a cos d + cos a sin d, cos(a + d) = cos a cos d - sin a sin d, with
        sin d from as many Taylor terms as max|d| needs for a truncation error below 1e-17 and
        cos d = sqrt(1 - sin^2 d) (> 0 for |d| <= 0.5 < pi/2). The few entries with |d| > 0.5
        are recomputed with libm; if there are many (or non-finite d), returns False.
        """
        z, sd, cd, t = buf
        np.multiply(d, d, out=z)
        z2max = float(z.max())
        big = None
        if z2max > self._TAYLOR_MAX**2:
            if not np.isfinite(z2max):
                return False
            big = np.flatnonzero(z > self._TAYLOR_MAX**2)
            if big.size * 8 > z.size:
                return False
            z2max = self._TAYLOR_MAX**2
        with np.errstate(over="ignore", invalid="ignore"):  # only in the entries fixed below
            _horner(z, _SIN_COEF[:_sin_terms(math.sqrt(z2max))], sd)
            sd *= d
            np.multiply(sd, sd, out=cd)
            np.subtract(1.0, cd, out=cd)
            np.sqrt(cd, out=cd)
            sa, ca = base
            s_out, c_out = trig
            np.multiply(sa, cd, out=s_out)
            np.multiply(ca, sd, out=t)
            s_out += t
            np.multiply(ca, cd, out=c_out)
            np.multiply(sa, sd, out=t)
            c_out -= t
        if big is not None:
            a = ang.reshape(-1)[big] + d.reshape(-1)[big]
            s_out.reshape(-1)[big] = np.sin(a)
            c_out.reshape(-1)[big] = np.cos(a)
        return True

    def _integrate_t(self, x, u, h):
        x = np.asarray(x, dtype=np.float64)
        u = np.asarray(u, dtype=np.float64)
        B = len(x)
        out = np.empty_like(x)
        if B == 0:
            return out
        n_chunks = -(-B // self.CHUNK)
        size = -(-B // n_chunks)  # equal chunks: at most two distinct sizes
        for start in range(0, B, size):
            stop = min(start + size, B)
            wk = self._work(stop - start, h)
            xt = wk.xt
            np.copyto(xt, x[start:stop].T)  # transposed in cache-sized pieces
            np.multiply(u[start:stop].T, wk.USCALE, out=wk.us)  # _input_terms
            for i in range(self.config.substeps):
                if i:
                    np.copyto(xt, wk.dest)
                self._rk4_chunk(xt, wk.us, h, wk)
            out[start:stop] = wk.dest.T
        return out

    def integrate_t(self, xt: np.ndarray, ut: np.ndarray) -> np.ndarray:
        """``integrate`` on transposed arrays: (12, B), (4, B) -> new (12, B) array, bit for bit
        the same numbers as ``integrate(xt.T, ut.T).T`` (the same chunked RK4 and work arrays,
        without the two transposes; the trajectory optimiser's forward pass runs on this layout).
        """
        xt = np.asarray(xt, dtype=np.float64)
        ut = np.asarray(ut, dtype=np.float64)
        B = xt.shape[1]
        out = np.empty((self.n_states, B))
        if B == 0:
            return out
        h = self.dt / self.config.substeps
        n_chunks = -(-B // self.CHUNK)
        size = -(-B // n_chunks)
        for start in range(0, B, size):
            stop = min(start + size, B)
            wk = self._work(stop - start, h)
            np.copyto(wk.xt, xt[:, start:stop])
            np.multiply(ut[:, start:stop], wk.USCALE, out=wk.us)
            for i in range(self.config.substeps):
                if i:
                    np.copyto(wk.xt, wk.dest)
                self._rk4_chunk(wk.xt, wk.us, h, wk)
            out[:, start:stop] = wk.dest
        return out

    def post_step_t(self, xt: np.ndarray, xnt: np.ndarray) -> np.ndarray:
        """``post_step`` on transposed (12, B) arrays (the crash freeze); may modify ``xnt``."""
        crashed = xt[2] <= 0.0
        if crashed.any():
            xnt[:, crashed] = xt[:, crashed]
        return xnt

    def _work(self, size: int, h: float) -> "_DroneWork":
        """Work arrays for a chunk size, kept per thread between calls (allocation is costly)."""
        tls = self.__dict__.get("_tls")
        if tls is None:  # created lazily: not pickled (Env.__getstate__ drops it)
            tls = self.__dict__.setdefault("_tls", threading.local())
        cache = getattr(tls, "work", None)
        if cache is None:
            cache = tls.work = {}
        wk = cache.get((size, h))
        if wk is None:
            if len(cache) >= 4:
                cache.pop(next(iter(cache)))
            wk = cache[(size, h)] = _DroneWork(size, self, h)
        return wk

    def _rk4_chunk(self, xt, us, h, wk):
        """One RK4 step of a (12, chunk) block; returns wk.dest (overwritten by the next call)."""
        f, base, trig, xs, K = self._f_core, wk.base, wk.trig, wk.xs, wk.K
        np.sin(xt[3:6], out=base[0])
        np.cos(xt[3:6], out=base[1])
        f(xt, base, us, K[0], wk)
        for i, c in ((1, 0.5 * h), (2, 0.5 * h), (3, h)):
            np.multiply(K[i - 1, 3:], c, out=xs[3:])  # xs[3:6] = angle offsets d
            shifted = self._shift_trig(base, xt[3:6], xs[3:6], trig, wk.tbuf)
            np.add(xs[6:], xt[6:], out=xs[6:])
            if not shifted:
                np.add(xs[3:6], xt[3:6], out=xs[3:6])
                np.sin(xs[3:6], out=trig[0])
                np.cos(xs[3:6], out=trig[1])
            f(xs, trig, us, K[i], wk)
        np.dot(wk.weights, wk.K2, out=wk.flat)  # h/6 (k1 + 2 k2 + 2 k3 + k4)
        np.add(xt, wk.flat2, out=wk.dest)
        return wk.dest

    def symbolic_dynamics(self, x, u):
        import sympy

        c = self.config
        F = sympy.Float
        sin, cos = sympy.sin, sympy.cos
        ph, th, ps = x[3], x[4], x[5]
        ub, vb, wb, p, q, r = x[6], x[7], x[8], x[9], x[10], x[11]
        T, l, mm, n = u[0], u[1], u[2], u[3]
        Rbi = sympy.Matrix([
            [cos(th) * cos(ps), sin(ph) * sin(th) * cos(ps) - cos(ph) * sin(ps),
             cos(ph) * sin(th) * cos(ps) + sin(ph) * sin(ps)],
            [cos(th) * sin(ps), sin(ph) * sin(th) * sin(ps) + cos(ph) * cos(ps),
             cos(ph) * sin(th) * sin(ps) - sin(ph) * cos(ps)],
            [-sin(th), sin(ph) * cos(th), cos(ph) * cos(th)]])
        vel = sympy.Matrix([ub, vb, wb])
        pos_ned = Rbi * vel
        pos_dot = [pos_ned[0], pos_ned[1], -pos_ned[2]]  # z is height: z = -z_ned
        W = sympy.Matrix([[1, sin(ph) * sin(th) / cos(th), cos(ph) * sin(th) / cos(th)],
                          [0, cos(ph), -sin(ph)],
                          [0, sin(ph) / cos(th), cos(ph) / cos(th)]])
        ang_dot = W * sympy.Matrix([p, q, r])
        g = F(c.g)
        vel_dot = (sympy.Matrix([0, 0, -T / F(c.m)]) + Rbi.T * sympy.Matrix([0, 0, g])
                   + sympy.Matrix([r * vb - q * wb, p * wb - ub * r, q * ub - p * vb]))
        Ixx, Iyy, Izz = F(c.Ixx), F(c.Iyy), F(c.Izz)
        rate_dot = [(Iyy - Izz) / Ixx * q * r + l / Ixx,
                    (Izz - Ixx) / Iyy * p * r + mm / Iyy,
                    (Ixx - Iyy) / Izz * p * q + n / Izz]
        return sympy.Matrix(pos_dot + list(ang_dot) + list(vel_dot) + rate_dot)

    # --- a stabilising guide controller (initial guesses of the trajectory optimiser) ----------
    #: gains of ``guide_action``: position / velocity (horizontal, vertical), attitude, rate loops
    #: (rates up to 10 rad/s: the Table 5.6 preset does not constrain them, see TrajOptConfig),
    #: and two shapes that are off at 0: ``glide`` (the height target rises by glide x the
    #: horizontal distance to the goal) and ``full_thrust`` (the thrust blends from the projection
    #: of the desired acceleration on the body axis to its norm). RSPD's guide starts use them to
    #: recover a drone that starts tilted near the ground (docs/benchmarks.md, session 19)
    GUIDE = dict(kp_xy=3.0, kd_xy=3.0, kp_z=3.0, kd_z=4.0, a_xy_max=6.0, k_att=8.0, eul_rate_max=10.0,
                 pqr_max=10.0, k_rate=25.0, glide=0.0, full_thrust=0.0)

    def guide_action(self, x: np.ndarray, gains: dict | None = None) -> np.ndarray:
        """(B, 4) actions of a cascaded hand-tuned controller that levels the drone and flies it to
        the goal position with an overdamped descent: position PD -> desired acceleration ->
        thrust and desired roll / pitch (yaw 0) -> attitude P with rate limits (inside the
        +-1.3 rad/s rate box) -> rate P with gyroscopic compensation -> moments, all clipped to the
        action box. Not optimal and not part of the model: ``esrl.trajopt.starts`` rolls it out in
        closed loop as the initial guess ``policy``, which keeps the drone off the ground and near
        the goal (the open-loop guesses crash, and the crash freeze leaves no gradient)."""
        G = self.GUIDE if gains is None else {**self.GUIDE, **gains}
        c = self.config
        x = np.atleast_2d(np.asarray(x, dtype=np.float64))
        # a gain is a number (all rows) or an array (B,) of one gain per row: (B, 1) columns for
        # the (B, k) products, (B,) vectors for the per-row ones
        col = {k: (np.asarray(v, dtype=np.float64).reshape(-1, 1) if np.ndim(v) else v) for k, v in G.items()}
        vec = {k: (v[:, 0] if np.ndim(v) else v) for k, v in col.items()}
        goal = np.asarray(self.goal, dtype=np.float64)
        ph, th, ps = x[:, 3], x[:, 4], x[:, 5]
        vel = self.dynamics_t(x.T, np.zeros((4, len(x))))[:3].T  # inertial velocity (z up)
        e = goal[:3] - x[:, :3]
        a = np.empty((len(x), 3))
        a[:, :2] = col["kp_xy"] * e[:, :2] - col["kd_xy"] * vel[:, :2]
        nrm = np.linalg.norm(a[:, :2], axis=1, keepdims=True)
        a[:, :2] *= np.minimum(1.0, col["a_xy_max"] / np.maximum(nrm, 1e-12))
        # the height target: the goal's, raised by ``glide`` x the horizontal distance to the goal
        # (a glide slope: 0 = descend at once, > 0 = stay up until the drone is over the goal)
        ez = e[:, 2] + vec["glide"] * np.linalg.norm(e[:, :2], axis=1)
        a[:, 2] = vec["kp_z"] * ez - vec["kd_z"] * vel[:, 2] + c.g
        a[:, 2] = np.maximum(a[:, 2], 0.2 * c.g)  # keep the thrust vector pointing up
        # thrust direction in the yaw frame: f1 = -T c(ph) s(th), f2 = T s(ph), f3 = T c(ph) c(th)
        cps, sps = np.cos(ps), np.sin(ps)
        f1 = cps * a[:, 0] + sps * a[:, 1]
        f2 = -sps * a[:, 0] + cps * a[:, 1]
        fn = np.sqrt(f1 ** 2 + f2 ** 2 + a[:, 2] ** 2)
        ph_d = np.arcsin(np.clip(f2 / fn, -0.9, 0.9))
        th_d = np.arctan2(-f1, a[:, 2])
        cph, sph, cth, sth = np.cos(ph), np.sin(ph), np.cos(th), np.sin(th)
        up = np.stack([-(cph * sth * cps + sph * sps), -(cph * sth * sps - sph * cps), cph * cth], axis=1)
        # thrust: the desired acceleration projected on the body up axis, blended by ``full_thrust``
        # with its whole norm (1: thrust for the whole acceleration while the drone still turns)
        T = c.m * ((1.0 - vec["full_thrust"]) * np.einsum("bi,bi->b", a, up)
                   + vec["full_thrust"] * np.linalg.norm(a, axis=1))
        # attitude: Euler-rate demands, mapped to body rates by W^-1
        er = np.clip(col["k_att"] * (np.stack([ph_d, th_d, -ps], axis=1) - x[:, 3:6]),
                     -col["eul_rate_max"], col["eul_rate_max"])
        pqr_d = np.stack([er[:, 0] - sth * er[:, 2], cph * er[:, 1] + sph * cth * er[:, 2],
                          -sph * er[:, 1] + cph * cth * er[:, 2]], axis=1)
        pqr_d = np.clip(pqr_d, -col["pqr_max"], col["pqr_max"])
        p_, q_, r_ = x[:, 9], x[:, 10], x[:, 11]
        gyro = np.stack([self._kp * q_ * r_, self._kq * p_ * r_, self._kr * p_ * q_], axis=1)
        inertia = np.array([c.Ixx, c.Iyy, c.Izz])
        mom = inertia * (col["k_rate"] * (pqr_d - x[:, 9:12]) - gyro)
        u = np.concatenate([T[:, None], mom], axis=1)
        return np.clip(u, self.action_low, self.action_high)

    def frozen(self, x: np.ndarray) -> np.ndarray:
        """A drone whose height is <= 0 has crashed: its state no longer changes."""
        return np.asarray(x)[:, 2] <= 0.0

    def to_absorbing(self, x: np.ndarray) -> np.ndarray:
        """The same states on the ground (height 0): crashed drones, whatever they were doing."""
        x = np.array(x, dtype=np.float64, copy=True)
        x[:, 2] = 0.0
        return x

    def post_step(self, x: np.ndarray, x_next: np.ndarray) -> np.ndarray:
        crashed = self.frozen(x)
        if crashed.any():
            x_next = np.array(x_next, copy=True)
            x_next[crashed] = x[crashed]
        return x_next


class _DroneWork:
    """Preallocated work arrays for one chunk of the drone's dynamics and RK4."""

    def __init__(self, size: int, env: "Drone | None" = None, h: float = 0.0):
        e = np.empty
        self.base = e((2, 3, size))
        self.trig = e((2, 3, size))
        self.xs = e((12, size))
        self.K = e((4, 12, size))
        self.K2 = self.K.reshape(4, 12 * size)
        self.weights = (h / 6.0) * np.array([1.0, 2.0, 2.0, 1.0])
        self.flat = e(12 * size)
        self.flat2 = self.flat.reshape(12, size)
        self.dest = e((12, size))
        self.t, self.S, self.A, self.Bv, self.G = (e(size) for _ in range(5))
        self.t3 = e((3, size))
        self.tbuf = [e((3, size)) for _ in range(4)]
        self.xt = e((12, size))
        self.us = e((4, size))
        if env is not None:
            c = env.config
            self.KCOL = np.array([[env._kp], [env._kq], [env._kr]])
            self.USCALE = np.array([[1.0 / c.m], [1.0 / c.Ixx], [1.0 / c.Iyy], [1.0 / c.Izz]])


# Taylor coefficients of sin(d)/d in z = d^2.
_SIN_COEF = [(-1.0) ** k / math.factorial(2 * k + 1) for k in range(9)]


def _sin_terms(dmax: float) -> int:
    """Number of terms of the sin series whose first omitted term is < 1e-17."""
    return next((k for k in range(1, 9) if dmax ** (2 * k + 1) / math.factorial(2 * k + 1) < 1e-17), 9)


def _horner(z: np.ndarray, coef: list[float], out: np.ndarray) -> None:
    """out = sum_k coef[k] z^k."""
    if len(coef) == 1:
        out.fill(coef[0])
        return
    np.multiply(z, coef[-1], out=out)
    for c in coef[-2:0:-1]:
        out += c
        out *= z
    out += coef[0]
