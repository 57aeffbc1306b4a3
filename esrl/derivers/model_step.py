"""The internal prediction model of the model-based derivers (QSPD, RSPD): x' = f^s(x, u).

Thesis 2.2.5 / 5.3: QSPD and RSPD predict with a *symbolic* transition model f^s, "obtained by
means of the forward Euler method" (the true transition is the RK4 step of ``env.step``).
:class:`ModelStep` offers both:

* ``method="euler"`` (the thesis): ``substeps`` explicit Euler steps of dt/substeps of the env's
  symbolic continuous dynamics F(x, u) (``env.symbolic.xdot``);
* ``method="rk4"`` (beyond the thesis): ``substeps`` classic RK4 steps, i.e. exactly the raw step
  of ``env.integrate`` / ``env.symbolic.step``.

``step_jac`` returns exact Jacobians dx'/dx (B, n, n) and dx'/du (B, n, m) by the chain rule
through the Euler / RK4 stages (the same recursion as ``env.symbolic.step_with_jacobians``).
For speed, F and its Jacobian [dF/dx, dF/du] are compiled from ``env.symbolic``'s expressions
into *one* numpy function (``sympy.lambdify(cse=True)``), so common subexpressions (the drone's
sines and cosines) are computed once per stage; the identically-zero entries are not compiled.

Fused one-period functions (a speed path; the same model): for RK4 (``FUSED_METHODS``) on small
systems (at most
``FUSED_MAX_STATES`` states and a one-period step expression ``env.symbolic.step_expr(method)`` of
at most ``FUSED_MAX_OPS`` operations after cse; decided from the expressions alone, so the choice is
deterministic) the whole period -- the ``substeps`` Euler / RK4 steps with the stages substituted
into F -- and its exact Jacobians (sympy derivatives of that composed expression) are compiled into
one numpy function each (:func:`esrl.envs.symbolic.compile_stacked`: shared subexpressions once,
the outputs as one matrix product). The pendulum's RK4 step with its Jacobians is then ~15 numpy
calls on (B,) rows and one small matrix product instead of four F / Jacobian evaluations, their
assembly and six batched 2 x 2 matrix products (session 7, B = 100: ``step_jac`` ~400 -> ~120 us
at load 5). The values equal the stage-wise ones up to rounding (the composed expression's
constants are folded, the sums taken in another order), so results agree to rounding, not bit
for bit; ``ModelStep(env, method, fused=False)`` keeps the stage-wise path.

Wrapping: the angles of the env's wrapped dims (``env.wrap_mask``) are wrapped into [-pi, pi) in
the prediction, like ``env.step`` does; the derivative of the wrap is taken as 1 (it is 1
everywhere except on the jump itself), so the Jacobians are unchanged by it.

Not modelled (non-smooth, documented choice): the env's other ``post_step`` effects, i.e. the
magman rail stops and the drone's crash freeze. The prediction is the smooth model; the true
``env.step`` applies them to the simulated trajectory.

Affine fast path: with forward Euler, one substep and control-affine dynamics (magman, the
pendulums; :attr:`ModelStep.affine`), x' = c(x) + J(x) u exactly; :meth:`ModelStep.affine_parts`
returns c and J once per state so that an action search costs one small matrix product per
trial point instead of an evaluation of F and its Jacobian.

Rewards: ``reward`` is the env's numeric reward rho(x, u, x'); ``reward_gradients`` returns
(rho, d rho/dx, d rho/du, d rho/dx') from the env's analytic reward gradients
(``env.reward_fn.gradients``, the numpy twin of the sympy reward) when the env has them, else from
``env.symbolic.reward_gradients``. Both are exact; the numpy one is the faster on the drone.
"""
from __future__ import annotations

import numpy as np

from esrl.envs.rk_jacobians import integrate_with_jacobians
from esrl.registry import ConfigError

METHODS = ("euler", "rk4")
#: the methods the fused one-period functions (module docstring) are used for by default: RK4 only.
#: Euler's stage-wise path is one F / Jacobian evaluation already (fused: ~30 % faster step_jac on
#: the pendulum and the magman, session 7); it stays stage-wise so that every Euler result (the
#: thesis' setting, Table 5.5) is bit for bit as before. ``ModelStep(..., fused=True)`` fuses it too.
FUSED_METHODS = ("rk4",)
#: the fused one-period functions are used up to this many states ...
FUSED_MAX_STATES = 4
#: ... and up to this many operations of the cse'd one-period step expression (the pendulum's RK4:
#: 41, its Euler step 8; the magman's RK4 124, the double pendulum's 271: stage-wise is faster there)
FUSED_MAX_OPS = 80


def check_method(method: str, what: str = "model") -> str:
    if method not in METHODS:
        raise ConfigError(f"{what} = {method!r} is invalid: must be one of {', '.join(repr(m) for m in METHODS)} "
                          f"(the prediction model x' = f^s(x, u): forward Euler as in the thesis, or the "
                          f"exact RK4 step)")
    return method


def require_symbolic(env, who: str):
    """env.symbolic, or a ConfigError saying that ``who`` needs the env's symbolic model."""
    from esrl.envs.base import Env

    if isinstance(env, Env) and type(env).symbolic_dynamics is Env.symbolic_dynamics:
        raise ConfigError(f"{who} needs the env's symbolic model (symbolic_dynamics): "
                          f"{type(env).__name__} does not implement it")
    try:
        return env.symbolic
    except NotImplementedError:
        raise ConfigError(f"{who} needs the env's symbolic model (symbolic_dynamics): "
                          f"{type(env).__name__} does not implement it") from None


class _FJ:
    """F(x, u) and [dF/dx, dF/du] compiled into one batched numpy function.

    Only the entries that depend on x or u are compiled (one ``lambdify(cse=True)`` call returns
    them as a list that is stacked in one go); constant entries are filled from a vector, the
    identically-zero ones left at zero.
    """

    def __init__(self, sym):
        import sympy

        n, m = sym.n_states, sym.n_actions
        self.n, self.m = n, m
        exprs = [sympy.sympify(e) for e in list(sym.xdot) + list(sym.jac_x.row_join(sym.jac_u))]
        self.size = len(exprs)  # n + n (n + m), row-major
        self.var_idx = np.array([i for i, e in enumerate(exprs) if not e.is_Number], dtype=np.int64)
        self.const_idx = np.array([i for i, e in enumerate(exprs) if e.is_Number and e != 0], dtype=np.int64)
        self.const_val = np.array([float(exprs[i]) for i in self.const_idx], dtype=np.float64)
        args = list(sym.x) + list(sym.u)
        keep = [exprs[i] for i in self.var_idx]
        self._f = sympy.lambdify(args, keep, modules="numpy", cse=True) if keep else None
        #: F is affine in u (dF/du does not depend on u): F(x, u) = F(x, 0) + dF/du(x) u
        us = set(sym.u)
        self.affine_u = not any(sympy.sympify(e).free_symbols & us for e in sym.jac_u)
        self._sym = sym
        self._aff = None

    def affine(self, X: np.ndarray):
        """(F(X, 0) (B, n), dF/du(X) (B, n, m)) for dynamics affine in u, from one function
        compiled (on first use) from these entries only."""
        n, m, B = self.n, self.m, X.shape[0]
        if self._aff is None:
            import sympy

            sym = self._sym
            zero = {u: sympy.Integer(0) for u in sym.u}
            exprs = [sympy.sympify(sympy.sympify(e).xreplace(zero)) for e in sym.xdot] + [sympy.sympify(e) for e in sym.jac_u]
            var = [i for i, e in enumerate(exprs) if not e.is_Number]
            const = [(i, float(e)) for i, e in enumerate(exprs) if e.is_Number and e != 0]
            f = sympy.lambdify(list(sym.x), [exprs[i] for i in var], modules="numpy", cse=True) if var else None
            self._aff = (f, np.array(var, dtype=np.int64), const)
        f, var, const = self._aff
        out = np.zeros((n + n * m, B))
        for i, v in const:
            out[i] = v
        if f is not None:
            vals = f(*X.T)
            try:
                out[var] = np.array(vals, dtype=np.float64)
            except ValueError:  # an entry came back as a scalar: broadcast it
                out[var] = np.array(np.broadcast_arrays(*vals))
        return out[:n].T.copy(), out[n:].T.reshape(B, n, m).copy()

    def __call__(self, X: np.ndarray, U: np.ndarray):
        """(F (B, n), dF/dx (B, n, n), dF/du (B, n, m))."""
        B, n, m = X.shape[0], self.n, self.m
        out = np.zeros((self.size, B))
        if self.const_idx.size:
            out[self.const_idx] = self.const_val[:, None]
        if self._f is not None:
            vals = self._f(*X.T, *U.T)
            try:
                out[self.var_idx] = np.array(vals, dtype=np.float64)
            except ValueError:  # an entry came back as a scalar: broadcast it
                out[self.var_idx] = np.array(np.broadcast_arrays(*vals))
        F = out[:n].T.copy()
        J = out[n:].T.reshape(B, n, n + m)
        return F, J[:, :, :n].copy(), J[:, :, n:].copy()


class _Fused:
    """The one-period step x' = f(x, u) (``substeps`` Euler / RK4 steps, stages substituted) and
    its exact Jacobians, compiled from the composed sympy expression into one numpy function each
    (:func:`esrl.envs.symbolic.compile_stacked`: common subexpressions once, the outputs as one
    matrix product).

    ``step(X, U)`` -> (B, n) next states, the dims ``wrap_idx`` wrapped into [-pi, pi) (as
    :meth:`ModelStep._wrap`); ``step_jac(X, U)`` -> (X' (B, n), dX'/dX (B, n, n), dX'/dU (B, n, m)),
    views of one (n (1 + n + m), B) array.
    """

    def __init__(self, sym, method: str, wrap_idx=()):
        from esrl.envs.symbolic import compile_stacked

        n, m = sym.n_states, sym.n_actions
        self.n, self.m = n, m
        self.wrap_idx = [int(i) for i in wrap_idx]
        f = sym.step_expr(method)
        args = list(sym.x) + list(sym.u)
        self._step = compile_stacked(args, list(f))
        # row-major Jacobians after the n values
        self._jac = compile_stacked(args, list(f) + list(f.jacobian(sym.x)) + list(f.jacobian(sym.u)))

    @staticmethod
    def _cse_ops(exprs) -> int:
        import sympy

        subs, red = sympy.cse(list(exprs))
        return int(sum(sympy.count_ops(e) for _, e in subs) + sum(sympy.count_ops(e) for e in red))

    @staticmethod
    def ops(sym, method: str) -> int:
        """Operations of the cse'd one-period step expression (the selection criterion)."""
        return _Fused._cse_ops(sym.step_expr(method))

    @staticmethod
    def one_substep(sym, method: str) -> list:
        """The sympy expressions of a single Euler / RK4 substep of h = dt / substeps (the stages
        substituted into F, as ``env.symbolic.euler_step`` / ``rk4_step`` build each substep)."""
        import sympy

        h = sympy.Float(sym.h)
        xs = list(sym.x)
        if method == "euler":
            return [a + h * b for a, b in zip(xs, sym._F_at(xs))]
        h2, h6 = sympy.Float(sym.h / 2), sympy.Float(sym.h / 6)
        k1 = sym._F_at(xs)
        k2 = sym._F_at([a + h2 * k for a, k in zip(xs, k1)])
        k3 = sym._F_at([a + h2 * k for a, k in zip(xs, k2)])
        k4 = sym._F_at([a + h * k for a, k in zip(xs, k3)])
        return [a + h6 * (p + 2 * q + 2 * r + s) for a, p, q, r, s in zip(xs, k1, k2, k3, k4)]

    @staticmethod
    def ops_within(sym, method: str, limit: int) -> bool:
        """``ops(sym, method) <= limit``, without the cse of a long composed expression when a cheap
        lower bound exceeds the limit already: substeps x the operations of one substep (every
        substep of the composition repeats them on other arguments). Why: that cse grows much
        faster than the expression (RK4, 1 / 2 / 3 substeps: pendulum 41 / 113 / 217 operations in
        0.2 / 0.3 / 0.6 s, magman 124 / 403 / 848 in 0.4 / 2.2 / 60 s, the double pendulum's
        2 substeps did not finish in 4 minutes), and the choice is only a speed path."""
        if sym.substeps > 1 and sym.substeps * _Fused._cse_ops(_Fused.one_substep(sym, method)) > limit:
            return False
        return _Fused.ops(sym, method) <= limit

    def _wrap_rows(self, out: np.ndarray) -> None:
        """Wrap the wrapped dims' rows of ``out`` in place, as ``ModelStep._wrap`` (the same
        operations, on contiguous rows)."""
        for i in self.wrap_idx:
            out[i] = (out[i] + np.pi) % (2.0 * np.pi) - np.pi

    def step(self, X: np.ndarray, U: np.ndarray) -> np.ndarray:
        """Next states (B, n), wrapped dims wrapped."""
        out = self._step(*X.T, *U.T)
        self._wrap_rows(out)
        return out.T

    def step_jac(self, X: np.ndarray, U: np.ndarray):
        """(next states (B, n) wrapped, dX'/dX (B, n, n), dX'/dU (B, n, m))."""
        B, n, m = X.shape[0], self.n, self.m
        out = self._jac(*X.T, *U.T)
        self._wrap_rows(out)
        return out[:n].T, out[n:n + n * n].T.reshape(B, n, n), out[n + n * n:].T.reshape(B, n, m)


class ModelStep:
    """x' = f^s(x, u) by ``"euler"`` or ``"rk4"`` from ``env.symbolic``, with exact Jacobians."""

    def __init__(self, env, method: str = "euler", fused: bool | None = None):
        """``fused``: use the fused one-period functions (module docstring); None (default) = for
        the ``FUSED_METHODS`` where the system is small enough (``FUSED_MAX_STATES``,
        ``FUSED_MAX_OPS``), False = never (the stage-wise path), True = always."""
        self.env = env
        self.method = check_method(method)
        self.sym = require_symbolic(env, f"the {method} prediction model")
        self.n, self.m = self.sym.n_states, self.sym.n_actions
        self.h = float(self.sym.h)
        self.substeps = int(self.sym.substeps)
        mask = np.asarray(getattr(env, "wrap_mask", np.zeros(self.n, bool)), dtype=bool)
        self.wrap_mask = mask if mask.any() else None
        self._wrap_idx = np.flatnonzero(mask)
        self._fj = _FJ(self.sym)
        if fused is not None and not isinstance(fused, (bool, np.bool_)):
            raise ValueError(f"fused = {fused!r} is invalid: must be None (automatic), True or False")
        if fused is None:
            fused = (self.method in FUSED_METHODS and self.n <= FUSED_MAX_STATES
                     and _Fused.ops_within(self.sym, self.method, FUSED_MAX_OPS))
        self._fused = _Fused(self.sym, self.method, self._wrap_idx) if fused else None
        #: a compiled plan rollout (esrl.derivers.compiled_rollout.StageRollout) that RSPD's
        #: plan_rollout uses instead of step / step_jac; set by the deriver (kernel option)
        self.rollout_kernel = None
        rf = getattr(env, "reward_fn", None)
        self._reward_grad = rf.gradients if rf is not None and hasattr(rf, "gradients") else self.sym.reward_gradients
        #: x' = c(x) + dx'/du(x) u exactly (see :meth:`affine_parts`): one forward Euler step of
        #: control-affine dynamics
        self.affine = self.method == "euler" and self.substeps == 1 and self._fj.affine_u
        #: rho depends on the current state only (not on u or x'), e.g. the chapter-2 rewards
        #: "on: state" without an action term: then it is constant over an action search
        free = self.sym.reward_expr.free_symbols
        self.reward_state_only = not (free & (set(self.sym.u) | set(self.sym.xn)))

    # --- prediction ------------------------------------------------------------------------------
    def _wrap(self, X: np.ndarray) -> np.ndarray:
        """Wrap the wrapped dims of X in place into [-pi, pi) (as ``env.wrap``)."""
        for i in self._wrap_idx:
            X[:, i] = (X[:, i] + np.pi) % (2.0 * np.pi) - np.pi
        return X

    def step(self, X: np.ndarray, U: np.ndarray) -> np.ndarray:
        """Predicted next states (B, n), wrapped dims wrapped."""
        X = np.atleast_2d(np.asarray(X, dtype=np.float64))
        U = np.atleast_2d(np.asarray(U, dtype=np.float64))
        if self._fused is not None:
            return self._fused.step(X, U)
        Xn = np.array(self.sym.step(X, U, self.method), dtype=np.float64)
        return self._wrap(Xn)

    def step_jac(self, X: np.ndarray, U: np.ndarray):
        """(X_next (B, n), dX_next/dX (B, n, n), dX_next/dU (B, n, m)); exact, wrap has derivative 1."""
        X = np.atleast_2d(np.asarray(X, dtype=np.float64))
        U = np.atleast_2d(np.asarray(U, dtype=np.float64))
        if self._fused is not None:
            return self._fused.step_jac(X, U)
        X, Jx, Ju = integrate_with_jacobians(self._fj, X, U, self.h, self.substeps, self.method)
        return self._wrap(X), Jx, Ju

    def affine_parts(self, X: np.ndarray):
        """(c (B, n), J (B, n, m)) with ``step(X, U) = wrap(c + J U)`` and ``dX_next/dU = J`` for
        every U, when :attr:`affine` (forward Euler, one substep, F affine in u):
        c = X + h F(X, 0), J = h dF/du(X). An action search then evaluates the prediction and
        its u-Jacobian without recompiling F per trial point (equal to :meth:`step_jac` up to
        rounding)."""
        if not self.affine:
            raise ValueError(f"{self!r}: the prediction is not affine in u (needs method 'euler', "
                             f"substeps 1 and control-affine dynamics)")
        X = np.atleast_2d(np.asarray(X, dtype=np.float64))
        F0, Bu = self._fj.affine(X)
        F0 *= self.h
        F0 += X
        Bu *= self.h
        return F0, Bu

    # --- reward ----------------------------------------------------------------------------------
    def reward(self, X: np.ndarray, U: np.ndarray, Xn: np.ndarray) -> np.ndarray:
        """rho(X, U, Xn) (B,)."""
        return np.asarray(self.env.reward(X, U, Xn), dtype=np.float64).reshape(-1)

    def reward_gradients(self, X: np.ndarray, U: np.ndarray, Xn: np.ndarray):
        """(rho (B,), d rho/dx (B, n), d rho/du (B, m), d rho/dx' (B, n))."""
        r, dx, du, dxn = self._reward_grad(X, U, Xn)
        B = len(X)
        return (np.asarray(r, dtype=np.float64).reshape(B),
                np.broadcast_to(np.asarray(dx, dtype=np.float64), (B, self.n)),
                np.broadcast_to(np.asarray(du, dtype=np.float64), (B, self.m)),
                np.broadcast_to(np.asarray(dxn, dtype=np.float64), (B, self.n)))

    def action_l1(self):
        """(w (m,), c (m,)) when the reward has the non-smooth term -sum_j w_j |u_j - c_j| (the
        ``abs`` reward's action part, c = the goal action); else None. The optimisers treat this
        kink exactly (OWL-QN style) instead of through the subgradient sign(0) = 0."""
        rf = getattr(self.env, "reward_fn", None)
        form = getattr(rf, "form", None)
        if form is None or getattr(rf, "r", None) is None:
            return None
        from esrl.envs.rewards import AbsReward

        if not isinstance(form, AbsReward) or not (np.asarray(rf.r) > 0).any():
            return None
        return float(rf.scale) * np.asarray(rf.r, dtype=np.float64), np.asarray(rf.goal_action, dtype=np.float64)

    def __repr__(self) -> str:
        return f"ModelStep({type(self.env).__name__}, method={self.method!r})"


def value_and_grad(model, X: np.ndarray):
    """(V (B,), grad V (B, n)) of a V model, through ``value_and_grad`` when it has one."""
    vg = getattr(model, "value_and_grad", None)
    if vg is not None:
        v, g = vg(X)
    else:
        v, g = model.value(X), model.grad(X)
    return np.asarray(v, dtype=np.float64).reshape(-1), np.asarray(g, dtype=np.float64).reshape(len(X), -1)
