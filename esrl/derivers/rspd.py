"""Robust symbolic policy derivation (RSPD), thesis section 5.3, Algorithm 7, (5.4)-(5.5).

Objective (ERRATA, chapter 5: only the last step of the plan counts):

    J(x, u_1..u_H) = rho(x_{H-1}, u_H, x_H) + gamma V(x_H),   x_0 = x,  x_k = f^s(x_{k-1}, u_k),

maximised over the whole plan within the action box; f^s is the prediction model
(:class:`esrl.derivers.model_step.ModelStep`: forward Euler as in the thesis, or the exact RK4
step). H = 1 is QSPD's R^s(x, u).

With ``path_weight`` epsilon > 0 (beyond the thesis) the rewards of the earlier steps are added with
weight epsilon, J + epsilon sum_{k<H} rho(x_{k-1}, u_k, x_k): a tie-breaker between plans with equally good
ends (see RSPDConfig.path_weight); their gradients enter the same adjoint pass.

With ``state_penalty`` mu > 0 (beyond the thesis) every predicted state x_1..x_L that leaves the
state box on ``state_penalty_dims`` costs mu (distance outside / span)^2
(:class:`esrl.derivers.box_penalty.BoxPenalty`): soft state constraints like the sampler's, also in
the adjoint pass (lambda_k gets -d pen/dx_k). With ``value_clip`` V is evaluated at the end
state clipped to the box (:class:`esrl.models.box_clipped.BoxClippedV`), so that V's extrapolation
outside the box cannot be exploited. With ``absorbing`` a plan ends at its first predicted
absorbing state (``env.frozen``, the crashed drone), whose value is the exact one
(:class:`esrl.models.absorbing.AbsorbingV`).

Gradient: exact, by the chain rule through the per-step Jacobians (an adjoint / backward pass, no
finite differences): with lambda_H = d rho/dx_H + gamma grad V(x_H),

    dJ/du_H = d rho/du_H + lambda_H . Ju_H,
    lambda_{H-1} = lambda_H . Jx_H + d rho/dx_{H-1},
    dJ/du_k = lambda_k . Ju_k,  lambda_{k-1} = lambda_k . Jx_k     (k = H-1 .. 1),

where Jx_k = dx_k/dx_{k-1}, Ju_k = dx_k/du_k. Plans of different lengths L_i <= H (adaptive
horizon) are batched by injecting the terminal terms of row i at step L_i; its actions beyond
L_i are held fixed.

Rollout kernel (``kernel``, a speed path): by default the rollout and the adjoint pass run compiled
(:mod:`esrl.derivers.compiled_rollout`: all rows and steps in one call, the adjoint products by
reverse mode through the sparse stage Jacobians, never forming the step Jacobians); ``kernel=numpy``
is the numpy path (``ModelStep.step_jac`` per step, dense step Jacobians, einsum). Both compute the
same objective and gradient up to rounding. The closed loop is sensitive to rounding, though: the
plan optimiser stops after ``iterations`` on plans that are not converged, so a last-bit difference
in a gradient can lead to another plan (drone, one model, 50 states: 2 of 50 returns identical,
S 22 % against 26 %; docs/benchmarks.md, session 10). Same kernel, same result.

Optimiser: the K simulated trajectories are optimised at once. Every start of every trajectory is a
row of one batched bounded quasi-Newton run (:func:`esrl.derivers.qspd.maximize_box`: the
two-metric projection method with, for H*m > 16 variables, an L-BFGS metric on the free
variables, per-row active sets, Armijo line searches on the projection arc and per-row step
lengths and convergence tests); each iteration is one forward pass with Jacobians and one
backward pass for all rows. ``iterations`` bounds the quasi-Newton iterations per decision.

Plan caching (Algorithm 7 as read in the ERRATA). Per trajectory (row) the deriver keeps the
cached plan u_cache (length L_c), its index z and the horizon. At every step, from the current
state x:

1. optimise new plans from ``random_starts`` random plans in the action box (drawn from the row's
   own random stream, see below) and from the shifted cached plan (its remaining actions
   u_cache[z:], padded with its last action to the current horizon); V_cand is the best J;
2. V_cache is the cached plan's remaining part re-evaluated from the current state,
   J(x, u_cache[z:L_c]) (the thesis stores the value found when the plan was made; re-evaluating
   it compares both plans from the same state and model, which differ once the prediction
   model is not exact);
3. if V_cand >= V_cache, or the cached plan is used up (z = L_c), or there is none, the new plan
   replaces the cache and z <- 0;
4. the action u_cache[z] is applied and z <- z + 1 (so a fresh plan contributes its first
   action only).

Rollout start (``first_plan = rollout``, beyond the thesis): a row without a plan to continue
(its first decision, or its cached plan used up) gets, in place of its extra random start, a plan
built by a closed loop on the prediction model: from x_0 = x, for k = 1..H, a short plan of
``rollout_horizon`` steps is maximised (the same objective with that horizon, from the previous
short plan shifted by one step and from the constant goal action), its first action becomes u_k
and x_k = f^s(x_{k-1}, u_k). Why: on the drone the optimiser of a long plan (H ~ 96) started from
random plans stops in crash local optima (J ~ -5e7 where the optimal trajectory's actions score
-1.5e5 with the same V, model 0, state 0; docs/benchmarks.md, session 12); the short plans cannot
see far but they hold the drone up, and their closed loop is a start near the good plan.

Guide start (``guide_start = true``, beyond the thesis): a row without a plan to continue also
gets the plan of the env's guide controller (``env.guide_action``, the drone's hand-tuned cascade
that ``esrl.trajopt`` starts its optimisations from) in closed loop on the prediction model, as
one more start; the plan kept is still the one of highest J, so V decides. Why: started on the
optimal trajectory's first H actions, model 0 of Table 5.7 succeeds from 46 of 50 states where
its own first plans succeed from 21, and at every failing state the optimal prefix scores higher
in RSPD's own objective than the plan RSPD found (benchmarks/rspd_oracle_start.py;
docs/benchmarks.md, session 16): the drone's failures are failures of the plan search.

Guide search (``guide_search`` = G > 0, beyond the thesis): the guide's gains are searched as
well. G quasi-random gain sets (each gain of the env's table scaled by a log-uniform factor) are
rolled out beside the ``guide_gains`` entries, and each fresh row keeps the ``guide_keep`` plans of
highest J among them as its starts: a search over a family of stabilising closed loops, judged by
V, before the local optimiser. With ``guide_refine`` = R each row then refines its gains in R rounds
of ``guide_refine_samples`` gain sets drawn around its best so far (Gaussian in the log-factors,
from the row's own stream; the step halves every round), a (1 + lambda) evolution strategy
(a row moves only to better gains). Rollouts and J cost forward passes only, batched over rows
and gain sets (drone, 50 states, H = 96: 1024 sets and 4 rounds of 64 in ~15 s); the optimiser
runs on the kept starts only. Why: with the three fixed gain sets of experiment=table5_7_guided
the best start scores about twice the optimal prefix's J; after the search and refinement the
median is within 3 % of it (model 0 of Table 5.7; docs/benchmarks.md, session 17).

Determinism: the random plans of a trajectory come from ``numpy.random.default_rng([seed, key])``
where ``key`` is a 64-bit hash of the trajectory's initial state (the state given to ``reset``),
so an episode gets the same random plans whatever batch it is simulated in.

Adaptive horizon (beyond the thesis; chapter 6 asks whether the horizon can be adaptive), with
``adaptive_horizon = true``: each trajectory starts with horizon H. At each step after the first,
if the value of the new state did not drop, V(x_k) >= V(x_{k-1}) (hill climbing works with the
current horizon), the horizon is shortened by one, down to ``min_horizon`` (capped at H: the pipeline may
lower H to the fitted model's horizon after the config was checked); if the value dropped,
the horizon is reset to H. New plans are made with the current horizon; a cached plan keeps its
own length.
"""
from __future__ import annotations

import hashlib
from dataclasses import dataclass, field

import numpy as np
from scipy.stats import qmc

from esrl.derivers import compiled_rollout
from esrl.derivers.base import Deriver
from esrl.derivers.box_penalty import BoxPenalty
from esrl.derivers.baseline import check_gamma
from esrl.derivers.model_step import ModelStep, check_method, require_symbolic, value_and_grad
from esrl.derivers.qspd import maximize_box
from esrl.envs.base import check_state_indices
from esrl.models.absorbing import AbsorbingV, absorbing_action
from esrl.models.box_clipped import BoxClippedV
from esrl.registry import ConfigError, register
from esrl.trajopt.kernels import use_numba


class DenseStepJacobians:
    """The step Jacobians Jx (Hm, N, n, n) and Ju (Hm, N, n, m) of a numpy rollout, zero for the
    steps beyond a row's length; ``vjp`` and ``adjoint`` as those of
    :class:`esrl.derivers.compiled_rollout.StageTape`."""

    def __init__(self, Jx: np.ndarray, Ju: np.ndarray):
        self.Jx, self.Ju = Jx, Ju

    def vjp(self, k: int, lam: np.ndarray):
        """(lambda . Ju_k (N, m), lambda . Jx_k (N, n)) for the step from x_k to x_{k+1}."""
        return np.einsum("bi,bij->bj", lam, self.Ju[k]), np.einsum("bi,bij->bj", lam, self.Jx[k])

    def adjoint(self, L, term, drdx, drdu, path_weight, Rs, AXN, AX, AU, dpen, J, G) -> None:
        """The backward pass of :func:`plan_value_and_grad` (the module docstring's recursion), as
        :meth:`esrl.derivers.compiled_rollout.StageTape.adjoint`: G (N, H, m) and the path rewards
        of J (N,) filled in place; ``Rs``, ``AXN``, ``AX``, ``AU`` None when path_weight is 0,
        ``dpen`` None without a penalty."""
        lam = np.zeros_like(term)
        Lmin, Lmax = int(L.min()), int(L.max())
        every = slice(None)  # rows selected by a mask that is all true: the same arithmetic, no copies
        for k in range(Lmax, 0, -1):  # step k: x_k = f(x_{k-1}, u_k) with u_k = P[:, k - 1]
            if dpen is not None:
                lam -= dpen[k - 1]
            # rows whose last step is k, and (with path_weight) rows whose step k is before their last
            end = every if Lmin == Lmax == k else (L == k if Lmin <= k else None)
            mid = (every if k < Lmin else (L > k if k < Lmax else None)) if path_weight else None
            if end is not None and end is not every and not end.any():
                end = None
            if mid is not None and mid is not every and not mid.any():
                mid = None
            if end is not None:
                lam[end] += term[end]
            if mid is not None:
                J[mid] += path_weight * Rs[k - 1, mid]
                lam[mid] += path_weight * AXN[k - 1, mid]
            G[:, k - 1], lam = self.vjp(k - 1, lam)
            if end is not None:
                G[end, k - 1] += drdu[end]
            if mid is not None:
                G[mid, k - 1] += path_weight * AU[k - 1, mid]
            if end is not None:
                lam[end] += drdx[end]
            if mid is not None:
                lam[mid] += path_weight * AX[k - 1, mid]


def plan_rollout(ms: ModelStep, X0: np.ndarray, P: np.ndarray, L: np.ndarray, jacobians: bool):
    """States x_0..x_Hm (Hm + 1, N, n) of plans P (N, H, m) from X0, Hm = max(L) (rows beyond
    their length hold their last state); with ``jacobians`` also an object whose ``adjoint``
    runs the backward pass of plan_value_and_grad and whose ``vjp(k, lam)`` gives the adjoint
    products of step k (zero for the steps beyond a row's length), else None.
    The compiled rollout of ``ms.rollout_kernel`` (esrl.derivers.compiled_rollout) when it has
    one, else ModelStep's numpy step."""
    kern = getattr(ms, "rollout_kernel", None)
    if kern is not None:
        return kern.rollout(X0, P, L, jacobians)
    N, H, m = P.shape
    n = X0.shape[1]
    Hm = int(L.max())
    xs = np.empty((Hm + 1, N, n))
    xs[0] = X0
    Jx = np.zeros((Hm, N, n, n)) if jacobians else None
    Ju = np.zeros((Hm, N, n, m)) if jacobians else None
    Lmin = int(L.min())
    for k in range(Hm):
        if k < Lmin:  # every row is alive at step k (the common case: one horizon for all rows)
            if jacobians:
                xs[k + 1], Jx[k], Ju[k] = ms.step_jac(xs[k], P[:, k])
            else:
                xs[k + 1] = ms.step(xs[k], P[:, k])
        else:
            xs[k + 1] = xs[k]
            a = np.flatnonzero(L > k)
            if jacobians:
                xs[k + 1, a], Jx[k, a], Ju[k, a] = ms.step_jac(xs[k, a], P[a, k])
            else:
                xs[k + 1, a] = ms.step(xs[k, a], P[a, k])
    return xs, (DenseStepJacobians(Jx, Ju) if jacobians else None)


def plan_value(ms: ModelStep, model, gamma: float, X0: np.ndarray, P: np.ndarray, L: np.ndarray,
               path_weight: float = 0.0, penalty: BoxPenalty | None = None, frozen=None) -> np.ndarray:
    """J (N,) of plans P (N, H, m) with lengths L (N,) from states X0 (N, n); with ``frozen``
    (env.frozen) a plan ends at its first absorbing state (:func:`absorbed_lengths`)."""
    L = np.asarray(L, dtype=np.int64)
    xs, _ = plan_rollout(ms, X0, P, L, jacobians=False)
    if frozen is not None:
        L = absorbed_lengths(frozen, xs, L)
    i = np.arange(len(L))
    xp, xL, uL = xs[L - 1, i], xs[L, i], P[i, L - 1]
    J = ms.reward(xp, uL, xL) + gamma * np.asarray(model.value(xL), dtype=np.float64).reshape(-1)
    if path_weight:
        R = _step_rewards(ms, xs, P, gradients=False)[0]
        Lmin = int(L.min())
        for k in range(1, int(L.max())):  # the rewards of the steps before the last
            a = slice(None) if k < Lmin else L > k
            J[a] += path_weight * R[k - 1, a]
    if penalty is not None:
        J -= np.sum(penalty.value(xs[1:]) * _alive(L, xs.shape[0] - 1), axis=0)
    return J


def absorbed_lengths(frozen, xs: np.ndarray, L: np.ndarray) -> np.ndarray:
    """The plan lengths cut at the first predicted absorbing state: min(L_i, first k >= 1 with
    frozen(x_k)). The env holds such a state for ever (the crashed drone), so what the plan's
    later actions would do is moot; its terminal value is the absorbing one (AbsorbingV)."""
    Hm, N, n = xs.shape[0] - 1, xs.shape[1], xs.shape[2]
    F = np.asarray(frozen(xs[1:].reshape(Hm * N, n)), dtype=bool).reshape(Hm, N) & (_alive(L, Hm) > 0)
    first = np.where(F.any(axis=0), F.argmax(axis=0) + 1, L)
    return np.minimum(L, first)


def _alive(L: np.ndarray, Hm: int) -> np.ndarray:
    """(Hm, N): 1 where step k = 1..Hm is part of row i's plan (k <= L_i), else 0."""
    return (np.arange(1, Hm + 1)[:, None] <= L[None, :]).astype(np.float64)


def _step_rewards(ms: ModelStep, xs: np.ndarray, P: np.ndarray, gradients: bool):
    """rho(x_{k-1}, u_k, x_k) of every step k = 1..Hm of every row, (Hm, N), in one batched call
    (and with ``gradients`` also d/dx_{k-1}, d/du_k, d/dx_k). Steps beyond a row's length are
    computed on its held states and not used."""
    Hm, N, n = xs.shape[0] - 1, xs.shape[1], xs.shape[2]
    m = P.shape[2]
    xa, xb = xs[:Hm].reshape(Hm * N, n), xs[1:].reshape(Hm * N, n)
    ua = P[:, :Hm].transpose(1, 0, 2).reshape(Hm * N, m)
    if not gradients:
        return (ms.reward(xa, ua, xb).reshape(Hm, N),)
    r, ax, au, axn = ms.reward_gradients(xa, ua, xb)
    return r.reshape(Hm, N), ax.reshape(Hm, N, n), au.reshape(Hm, N, m), axn.reshape(Hm, N, n)


def plan_value_and_grad(ms: ModelStep, model, gamma: float, X0: np.ndarray, P: np.ndarray, L: np.ndarray,
                        path_weight: float = 0.0, penalty: BoxPenalty | None = None, frozen=None):
    """(J (N,), dJ/dP (N, H, m)) by the adjoint pass (module docstring); ``frozen`` as in plan_value
    (the actions after a plan's absorbing state get gradient 0)."""
    L = np.asarray(L, dtype=np.int64)
    N, H, m = P.shape
    xs, jac = plan_rollout(ms, X0, P, L, jacobians=True)
    if frozen is not None:
        L = absorbed_lengths(frozen, xs, L)
    i = np.arange(N)
    xp, xL, uL = xs[L - 1, i], xs[L, i], P[i, L - 1]
    r, drdx, drdu, drdxn = ms.reward_gradients(xp, uL, xL)
    v, gv = value_and_grad(model, xL)
    J = r + gamma * v
    G = np.zeros((N, H, m))
    term = drdxn + gamma * gv
    if path_weight:
        Rs, AX, AU, AXN = _step_rewards(ms, xs, P, gradients=True)
    if penalty is not None:  # the penalty on every predicted state x_1..x_L
        alive = _alive(L, xs.shape[0] - 1)
        pen, dpen = penalty.value_and_grad(xs[1:])
        J -= np.sum(pen * alive, axis=0)
        dpen *= alive[:, :, None]
    jac.adjoint(L, term, drdx, drdu, path_weight, *((Rs, AXN, AX, AU) if path_weight else (None,) * 4),
                dpen if penalty is not None else None, J, G)
    return J, G


#: the starts of a plan made without one to continue (RSPDConfig.first_plan)
FIRST_PLANS = ("random", "rollout")


@dataclass
class RSPDConfig:
    #: plan length H (the thesis uses 2..40; the drone experiments ~32)
    horizon: int = 10
    #: ESRL (5.4): use the horizon H that the horizon-weighted fitness estimated for the fitted
    #: model (set by the pipeline before binding); ``horizon`` is used when the model has none
    horizon_from_model: bool = True
    #: the smallest horizon taken from a model (beyond the thesis): a model's H below it is raised.
    #: The H estimated from a poorly fitted V can be too short to see the goal (pendulum: H = 3
    #: gave 22 % success, the same model with H = 10 gave 100 %)
    min_model_horizon: int = 10
    #: the prediction model f^s: "euler" (thesis) or "rk4" (exact; beyond the thesis)
    model: str = "euler"
    #: quasi-Newton iterations per decision (upper bound)
    iterations: int = 30
    #: the bound at a decision where some row has no plan to continue (an episode's first decision,
    #: mostly; beyond the thesis); null = ``iterations``. Why: the first plan is made from starts
    #: far from the optimum, later plans from the previous plan shifted by one step
    first_iterations: int | None = None
    #: number of random start plans per decision (the shifted cached plan is always a start too)
    random_starts: int = 1
    #: shorten the horizon while the value keeps rising (module docstring; beyond the thesis)
    adaptive_horizon: bool = False
    #: the shortest horizon of the adaptive rule
    min_horizon: int = 1
    #: random plans: stream of each episode from (seed, its initial state)
    seed: int = 0
    #: discount factor; experiments set it equal to the learner's gamma
    gamma: float = 0.9999
    #: L-BFGS memory (pairs)
    memory: int = 8
    #: stop when the relative ascent of an iteration is below this
    ftol: float = 1e-12
    #: stop when a step is below this (in units of the action range)
    xtol: float = 1e-9
    #: stop when the projected gradient (box units) is below gtol * max(1, |J|)
    gtol: float = 1e-10
    #: weight epsilon of the rewards of the plan's steps before the last (beyond the thesis, whose
    #: objective (5.4) counts the last step only). Why: many plans reach equally good end states, so
    #: the last-step objective leaves the first action (the one applied) nearly free and the policy
    #: chatters near the goal (pendulum, Table 5.3 state 29: R -29.3 against the reference's -2.4;
    #: with 0.01: -3.7). A small epsilon breaks the tie towards the cheapest path; 1 (the plain sum
    #: of rewards) makes the policy myopic, the fitted V being off the rewards' scale. 0 is the
    #: thesis' objective. Measured (docs/benchmarks.md, session 5), 15 Table 5.3 models, Euler:
    #: median / mean O 93.4 / 88.4 % with 0, 97.5 / 93.8 % with 0.01; magman Table 5.5 likewise.
    path_weight: float = 0.01
    #: weight mu of the state-box penalty (beyond the thesis, whose RSPD has no state constraints):
    #: J - mu sum_{k=1..L} sum_{d in dims} (v_d(x_k) / span_d)^2 with v_d(x) the distance of x_d
    #: outside [state_low_d, state_high_d] (esrl.derivers.box_penalty). Why: the fitted V has never
    #: seen states outside the box the sampler kept its trajectories in. 0 = off (thesis).
    state_penalty: float = 0.0
    #: the state dims the penalty applies to; null = all (on the drone e.g. [2, 3, 4, 5]: the height
    #: and the Euler angles, the dims the trajectory optimiser constrains; no preset sets it)
    state_penalty_dims: list[int] | None = None
    #: evaluate V at the plan's end state clipped to the state box (esrl.models.box_clipped; beyond
    #: the thesis): a fitted V extrapolates wildly outside the box it was fitted in, and the plan
    #: optimiser exploits that on diverging predictions (drone: V ~ 1e17). False = thesis.
    value_clip: bool = False
    #: value the env's absorbing states exactly (beyond the thesis; esrl.models.absorbing): a plan
    #: ends at its first predicted state the env can never leave (env.frozen: the crashed drone),
    #: valued rho(x, u_goal, x) / (1 - gamma) instead of the fitted V, which has never seen a crash
    #: away from the goal. Needs gamma < 1; False = thesis (the prediction ignores the freeze).
    absorbing: bool = False
    #: with ``absorbing``: how many steps a predicted absorbing state's reward counts, rho * steps
    #: (beyond the thesis); null = rho / (1 - gamma), the discounted value. Why: the closed loop's
    #: return is the undiscounted sum over the episode, in which a crash at step t holds its reward
    #: for the remaining T - t steps (drone: ~250 of 300), while 1 / (1 - 0.99) = 100 prices a
    #: crash near the goal as cheaper than it is (docs/benchmarks.md, session 13)
    absorbing_steps: float | None = None
    #: the start of a plan made without one to continue (module docstring, "Rollout start"; beyond
    #: the thesis): "random" = a random plan (thesis), "rollout" = the closed loop of short plans
    first_plan: str = "random"
    #: the plan length of the short plans of the rollout start
    rollout_horizon: int = 10
    #: one more start for a plan made without one to continue (module docstring, "Guide start";
    #: beyond the thesis): the env's guide controller (``env.guide_action``, the drone's) in
    #: closed loop on the prediction model. Needs an env with a guide controller
    guide_start: bool = False
    #: with ``guide_start``: the guide controller's gains, one start per entry, each a dict of
    #: overrides of the env's own (drone: ``Drone.GUIDE``; {} = the env's gains). The drone's own
    #: gains descend slowly; faster ones are better starts of a kamikaze strike (session 16)
    guide_gains: list[dict[str, float]] = field(default_factory=lambda: [{}])
    #: with ``guide_start``: a search over the guide's gains (module docstring, "Guide search";
    #: beyond the thesis): this many quasi-random gain sets (scrambled Halton, from ``seed``), each
    #: gain its env value times a log-uniform factor in ``guide_search_range``, are rolled out
    #: beside the ``guide_gains`` entries, and each fresh row keeps the ``guide_keep`` of these
    #: plans with the highest J as its starts. 0 = no search: every ``guide_gains`` entry is a start
    guide_search: int = 0
    #: the factor range [low, high] of the gains of the guide search (0 < low <= high)
    guide_search_range: list[float] = field(default_factory=lambda: [0.3, 8.0])
    #: with ``guide_search`` > 0: overrides of the env's gains as the centre of the search (each
    #: searched gain is its value here times the factor). A gain whose centre is 0 is not searched
    #: (a factor cannot move it), so e.g. the drone's ``glide`` (0 in Drone.GUIDE) is searched only
    #: when given here; {} = the env's own table
    guide_search_base: dict[str, float] = field(default_factory=dict)
    #: with ``guide_search`` > 0: the number of guide starts each fresh row keeps (the best by J)
    guide_keep: int = 3
    #: with ``guide_search`` > 0: rounds of a per-row refinement of the gains after the search (an
    #: evolution strategy in the log-factors: each round, ``guide_refine_samples`` gain sets per row
    #: around the row's best so far, with a step half the previous round's); 0 = none
    guide_refine: int = 0
    #: with ``guide_refine``: gain sets per row and round
    guide_refine_samples: int = 32
    #: how plans are rolled out (a speed path; the same model): "auto" = compiled by numba when it
    #: is installed (esrl.derivers.compiled_rollout: one call for all rows and steps, the adjoint by
    #: reverse mode through the sparse stage Jacobians; equal to the numpy path up to rounding),
    #: "numba" = compiled or an error, "numpy" = ModelStep's numpy step and dense step Jacobians
    #: (the path of every result before session 10)
    kernel: str = "auto"
    #: not used by this deriver: accepted so that the Table 2.1 bench presets compose with it
    grid_points: list[int] = field(default_factory=list)

    def __post_init__(self) -> None:
        check_gamma(self.gamma)
        check_method(self.model)
        use_numba(self.kernel, "kernel")  # a valid name, and numba installed if it is required
        for name, low in (("horizon", 1), ("iterations", 1), ("random_starts", 0), ("min_horizon", 1), ("memory", 1),
                          ("min_model_horizon", 1), ("rollout_horizon", 1)):
            v = getattr(self, name)
            if isinstance(v, bool) or int(v) != v or v < low:
                raise ConfigError(f"{name} = {v} is invalid: must be an integer >= {low}")
            setattr(self, name, int(v))
        if self.first_plan not in FIRST_PLANS:
            raise ConfigError(f"first_plan = {self.first_plan!r} is invalid: valid values are "
                              f"{', '.join(map(repr, FIRST_PLANS))}")
        if self.min_horizon > self.horizon:
            raise ConfigError(f"min_horizon = {self.min_horizon} is invalid: must be <= horizon = {self.horizon}")
        if isinstance(self.seed, bool) or int(self.seed) != self.seed or self.seed < 0:
            raise ConfigError(f"seed = {self.seed} is invalid: must be an integer >= 0")
        if not (np.isfinite(self.path_weight) and 0.0 <= self.path_weight <= 1.0):
            raise ConfigError(f"path_weight = {self.path_weight} is invalid: must be a number in [0, 1]")
        if not self.guide_gains:
            raise ConfigError("guide_gains = [] is invalid: give at least one dict of gains ({} = the env's own)")
        for name in ("guide_search", "guide_keep", "guide_refine", "guide_refine_samples"):
            v = getattr(self, name)
            low = 0 if name in ("guide_search", "guide_refine") else 1
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < low:
                raise ConfigError(f"{name} = {v} is invalid: must be an integer >= {low}")
        r = list(self.guide_search_range)
        if not (len(r) == 2 and all(isinstance(v, (int, float)) and np.isfinite(v) for v in r) and 0 < r[0] <= r[1]):
            raise ConfigError(f"guide_search_range = {r} is invalid: must be [low, high] with 0 < low <= high")
        self.guide_search_range = [float(v) for v in r]
        if self.guide_refine and not self.guide_search:
            raise ConfigError(f"guide_refine = {self.guide_refine} needs guide_search > 0 (it refines the search's "
                              f"best gains); set guide_search or guide_refine = 0")
        for k, v in self.guide_search_base.items():
            if not (isinstance(v, (int, float)) and np.isfinite(v) and v >= 0):
                raise ConfigError(f"guide_search_base.{k} = {v!r} is invalid: must be a finite number >= 0")
        self.guide_search_base = {k: float(v) for k, v in self.guide_search_base.items()}
        if self.guide_search_base and not self.guide_search:
            raise ConfigError(f"guide_search_base = {self.guide_search_base} needs guide_search > 0 (it is the "
                              f"centre of the search); set guide_search or guide_search_base = {{}}")
        if self.guide_search and not self.guide_start:
            raise ConfigError(f"guide_search = {self.guide_search} needs guide_start = true (it searches the guide "
                              f"start's gains); set guide_start = true or guide_search = 0")
        if self.first_iterations is not None and not (isinstance(self.first_iterations, int) and self.first_iterations >= 1):
            raise ConfigError(f"first_iterations = {self.first_iterations} is invalid: must be an integer >= 1, "
                              f"or null (= iterations)")
        if self.absorbing_steps is not None and not (np.isfinite(self.absorbing_steps) and self.absorbing_steps > 0):
            raise ConfigError(f"absorbing_steps = {self.absorbing_steps} is invalid: must be a finite number > 0 "
                              f"or null (rho / (1 - gamma))")
        if self.absorbing and self.absorbing_steps is None and not self.gamma < 1.0:
            raise ConfigError(f"absorbing = true needs gamma < 1 (the absorbing value is rho / (1 - gamma)); "
                              f"gamma = {self.gamma}")
        if not (np.isfinite(self.state_penalty) and self.state_penalty >= 0.0):
            raise ConfigError(f"state_penalty = {self.state_penalty} is invalid: must be a finite number >= 0")
        self.state_penalty_dims = check_state_indices("state_penalty_dims", self.state_penalty_dims, "all dims")
        for name in ("ftol", "xtol", "gtol"):
            v = getattr(self, name)
            if not (np.isfinite(v) and v >= 0):
                raise ConfigError(f"{name} = {v} is invalid: must be a finite number >= 0")


def searched_names(table: dict) -> list[str]:
    """The gains of ``table`` that the guide search scales: the nonzero ones, sorted."""
    return sorted(k for k, v in table.items() if v != 0)


def searched_gains(table: dict, n: int, factor_range: list[float], seed: int) -> list[dict[str, float]]:
    """``n`` quasi-random gain sets of the guide search: every nonzero gain of ``table`` times a
    factor exp(U(log low, log high)), the U from a scrambled Halton sequence (scipy.stats.qmc)
    seeded by ``seed``, so the same config gives the same sets (the zero gains are left out, so a
    table that gains a zero entry keeps its sets)."""
    names = searched_names(table)
    z = qmc.Halton(len(names), scramble=True, seed=seed).random(n)
    lo, hi = np.log(factor_range[0]), np.log(factor_range[1])
    f = np.exp(lo + z * (hi - lo))
    return [{k: float(table[k] * f[i, j]) for j, k in enumerate(names)} for i in range(n)]


def episode_key(x0_row: np.ndarray) -> int:
    """64-bit key of an initial state (its float64 bytes)."""
    b = np.ascontiguousarray(np.asarray(x0_row, dtype=np.float64)).tobytes()
    return int.from_bytes(hashlib.blake2b(b, digest_size=8).digest(), "little")


@register("deriver", "rspd", config=RSPDConfig)
class RSPDDeriver(Deriver):
    requires = frozenset({"value", "grad"})

    def __init__(self, config: RSPDConfig):
        super().__init__(config)
        self.ms: ModelStep | None = None
        self._K = None
        self.last_info: dict = {}

    def check_env(self, env) -> None:
        require_symbolic(env, "deriver=rspd")
        if self.config.guide_start and not callable(getattr(env, "guide_action", None)):
            raise ConfigError(f"deriver=rspd: guide_start = true needs an env with a guide controller "
                              f"(guide_action), which env={env.plugin_name} has not; valid: env=drone, "
                              f"or guide_start = false")
        known = getattr(env, "GUIDE", None)  # an env without a gains table takes any names
        if self.config.guide_start and known is not None:
            for g in self.config.guide_gains:
                bad = sorted(set(g) - set(known))
                if bad:
                    raise ConfigError(f"deriver=rspd: guide_gains has unknown gains {bad} for env={env.plugin_name}; "
                                      f"valid: {sorted(known)}")
        bad = sorted(set(self.config.guide_search_base) - set(known)) if known is not None else []
        if self.config.guide_search and bad:
            raise ConfigError(f"deriver=rspd: guide_search_base has unknown gains {bad} for env={env.plugin_name}; "
                              f"valid: {sorted(known)}")
        if self.config.guide_search and known is None:
            raise ConfigError(f"deriver=rspd: guide_search = {self.config.guide_search} needs an env with a table of "
                              f"guide gains (GUIDE), which env={env.plugin_name} has not; valid: env=drone, "
                              f"or guide_search = 0")
        dims = self.config.state_penalty_dims
        if dims is not None and any(d >= env.n_states for d in dims):  # (BoxPenalty, built at bind, checks too late)
            raise ConfigError(f"deriver=rspd: state_penalty_dims = {list(dims)} is invalid for env={env.plugin_name}: "
                              f"valid state indices 0..{env.n_states - 1} ({', '.join(env.state_names)})")

    def bind(self, env, model) -> None:
        super().bind(env, model)
        self.check_env(env)
        self.ms = ModelStep(env, self.config.model)
        if self.config.kernel != "numpy":
            self.ms.rollout_kernel = compiled_rollout.build(self.ms)
            if self.ms.rollout_kernel is None and self.config.kernel == "numba":
                raise ConfigError(f"deriver=rspd: kernel = 'numba' but the {self.config.model} prediction model of "
                                  f"env={env.plugin_name} could not be compiled; use kernel = 'auto' or 'numpy'")
        self.lo = np.asarray(env.action_low, dtype=np.float64)
        self.hi = np.asarray(env.action_high, dtype=np.float64)
        c = self.config
        if c.value_clip:  # the deriver's view of V; the pipeline's model is left as it is
            self.model = BoxClippedV(model, env.state_low, env.state_high)
        self.frozen = None
        if c.absorbing:  # outside the clip: a crashed state is judged before it is clipped back into the box
            self.model = AbsorbingV(self.model, env, self.ms.reward_gradients, c.gamma, c.absorbing_steps)
            self.frozen = env.frozen
        self.penalty = (BoxPenalty(env.state_low, env.state_high, c.state_penalty_dims, c.state_penalty)
                        if c.state_penalty > 0 else None)
        self.guide_candidates = list(c.guide_gains)
        if c.guide_start and c.guide_search:
            base = {**env.GUIDE, **c.guide_search_base}
            self.guide_candidates += searched_gains(base, c.guide_search, c.guide_search_range, c.seed)
            self._gain_names = sorted(env.GUIDE)
            self._gain_table = table = np.array([base[k] for k in self._gain_names], dtype=np.float64)
            # the columns the search scales (the refinement moves these only)
            searched = set(searched_names(base))
            self._searched = np.array([k in searched for k in self._gain_names])
            # every candidate's full gain set, (G, d): the guide_gains entries first
            self._gain_values = np.array([[g.get(k, table[j]) for j, k in enumerate(self._gain_names)]
                                          for g in self.guide_candidates], dtype=np.float64)
        self._K = None

    # --- per-trajectory state ----------------------------------------------------------------------
    def reset(self, x0: np.ndarray) -> None:
        X0 = np.atleast_2d(np.asarray(x0, dtype=np.float64))
        K, H, m = X0.shape[0], self.config.horizon, self.env.n_actions
        self._K = K
        self._rngs = [np.random.default_rng([self.config.seed, episode_key(x)]) for x in X0]
        self.cache = np.zeros((K, H, m))   # cached plans (padded to H)
        self.cache_len = np.zeros(K, dtype=np.int64)  # L_c (0: no cache)
        self.index = np.zeros(K, dtype=np.int64)      # z
        self.v_made = np.full(K, -np.inf)            # value of the cached plan when it was made
        self.horizons = np.full(K, H, dtype=np.int64)
        self._v_prev: np.ndarray | None = None
        self._gamma = np.full(K, np.nan)  # L-BFGS scaling of the cached plan's optimisation

    def _random_plans(self) -> np.ndarray:
        H, m = self.config.horizon, self.env.n_actions
        return np.stack([rng.uniform(self.lo, self.hi, size=(H, m)) for rng in self._rngs])

    def objective(self, X: np.ndarray, P: np.ndarray, L=None):
        """(J (N,), dJ/dP (N, H, m)) for plans P (N, H, m) (lengths L, default H) from X (N, n)."""
        P = np.asarray(P, dtype=np.float64)
        if P.ndim == 2:
            P = P[:, :, None]
        L = np.full(len(P), P.shape[1]) if L is None else np.broadcast_to(np.asarray(L, np.int64), (len(P),))
        return plan_value_and_grad(self.ms, self.model, self.config.gamma, np.atleast_2d(X), P, L,
                                   self.config.path_weight, self.penalty, self.frozen)

    def _flat_objective(self, X: np.ndarray, L: np.ndarray, H: int):
        """fg(U, rows) for maximize_box: J and dJ/dU (rows, H m) of the flat plans U from the
        states X[rows] with lengths L[rows]."""
        c, m = self.config, self.env.n_actions

        def fg(U, rows):
            J, G = plan_value_and_grad(self.ms, self.model, c.gamma, X[rows], U.reshape(len(rows), H, m), L[rows],
                                       c.path_weight, self.penalty, self.frozen)
            return J, G.reshape(len(rows), H * m)
        return fg

    def rollout_plan(self, X: np.ndarray) -> np.ndarray:
        """The rollout start (module docstring) of plans of length ``horizon`` from the states X
        (K, n): (K, H, m). Deterministic; each row's plan is independent of the other rows."""
        c = self.config
        X = np.atleast_2d(np.asarray(X, dtype=np.float64))
        K, H, Hs, m = X.shape[0], c.horizon, c.rollout_horizon, self.env.n_actions
        goal = np.broadcast_to(np.tile(absorbing_action(self.env), Hs), (K, Hs * m))
        lo = np.broadcast_to(np.tile(self.lo, Hs), (2 * K, Hs * m))
        hi = np.broadcast_to(np.tile(self.hi, Hs), (2 * K, Hs * m))
        Ls = np.full(2 * K, Hs)
        plan = np.empty((K, H, m))
        short = goal.copy()
        x = X.copy()
        ar = np.arange(K)
        for k in range(H):  # two starts per row: the shifted short plan, then the goal action
            fg = self._flat_objective(np.concatenate([x, x]), Ls, Hs)
            with np.errstate(all="ignore"):  # a diverging prediction is just a bad plan
                res = maximize_box(fg, np.concatenate([short, goal]), lo, hi, max_iter=c.iterations,
                                   memory=c.memory, ftol=c.ftol, xtol=c.xtol, gtol=c.gtol)
            F = np.where(np.isnan(res.f), -np.inf, res.f).reshape(2, K)
            best = res.u.reshape(2, K, Hs * m)[np.argmax(F, axis=0), ar]
            plan[:, k] = best[:, :m]  # finite: maximize_box only moves a row along finite gradients
            x = self.ms.step(x, plan[:, k])
            short = np.concatenate([best[:, m:], best[:, -m:]], axis=1)  # shifted, padded with its last action
        return plan

    def guide_plan(self, X: np.ndarray, gains: dict | None = None) -> np.ndarray:
        """The guide start (module docstring) of plans of length ``horizon`` from the states X
        (K, n): the env's guide controller (with ``gains`` overriding its own) in closed loop on the
        prediction model, (K, H, m)."""
        X = np.atleast_2d(np.asarray(X, dtype=np.float64))
        plan = np.empty((X.shape[0], self.config.horizon, self.env.n_actions))
        x = X.copy()
        kw = {"gains": dict(gains)} if gains else {}
        with np.errstate(all="ignore"):  # a diverging prediction is just a bad start
            for k in range(plan.shape[1]):
                plan[:, k] = np.clip(self.env.guide_action(x, **kw), self.lo, self.hi)
                x = self.ms.step(x, plan[:, k])
        # a non-finite action (from a diverged prediction) would poison the optimiser's row
        return np.where(np.isfinite(plan), plan, (self.lo + self.hi) / 2)

    def guide_starts(self, X: np.ndarray, L: np.ndarray) -> list[np.ndarray]:
        """The guide starts (K, H, m) of the states X (K, n) with plan lengths L (K,): one per
        ``guide_gains`` entry, or with ``guide_search`` the ``guide_keep`` plans of highest J of
        each row among all candidate gain sets (best first), then refined (``guide_refine``)."""
        c = self.config
        if not c.guide_search:
            return [self.guide_plan(X, g) for g in c.guide_gains]
        G, d = self._gain_values.shape
        best = self._best_guides(X, L, np.broadcast_to(self._gain_values[:, None], (G, X.shape[0], d)), None)
        if c.guide_refine:
            lo, hi = np.log(c.guide_search_range[0]), np.log(c.guide_search_range[1])
            S = c.guide_refine_samples
            # each row's own stream (from its state, like the random plans): batch-independent
            cols = self._searched
            ds = int(cols.sum())
            noise = np.stack([np.random.default_rng([c.seed, episode_key(x), 1]).standard_normal((c.guide_refine, S, ds))
                              for x in X], axis=2)  # (rounds, S, K, ds)
            sigma = (hi - lo) / 4
            for r in range(c.guide_refine):
                with np.errstate(divide="ignore"):  # a best gain of 0 (a fixed entry): -inf, clipped to low
                    z_best = np.log(best[2][0][:, cols] / self._gain_table[cols])  # (K, ds): each row's best log-factors
                z = np.clip(z_best[None] + sigma * noise[r], lo, hi)  # (S, K, ds)
                values = np.repeat(best[2][0][None], S, axis=0)  # the gains not searched stay the row's best's
                values[:, :, cols] = self._gain_table[cols] * np.exp(z)
                best = self._best_guides(X, L, values, best)
                sigma /= 2
        return list(best[1])

    def _best_guides(self, X: np.ndarray, L: np.ndarray, values: np.ndarray, best):
        """Each row's ``guide_keep`` best guide plans among ``best`` (J (keep, K), plans (keep, K, H,
        m), gains (keep, K, d), best first; None = none yet) and the guide plans with the gains
        ``values`` (C, K, d) (row i of candidate j: gains values[j, i]), rolled out in chunks of
        about 4096 plans; ties go to the earlier plan."""
        K, keep = X.shape[0], self.config.guide_keep
        ar = np.arange(K)
        step = max(1, 4096 // K)
        for j0 in range(0, len(values), step):
            v = values[j0:j0 + step]
            C = len(v)
            gains = {k: v[:, :, j].reshape(C * K) for j, k in enumerate(self._gain_names)}
            XC = np.tile(X, (C, 1))
            P = self.guide_plan(XC, gains)
            J = self._plan_values(XC, P, np.tile(L, C)).reshape(C, K)
            P = P.reshape(C, K, *P.shape[1:])
            if best is not None:
                J, P, v = np.concatenate([best[0], J]), np.concatenate([best[1], P]), np.concatenate([best[2], v])
            top = np.argsort(-J, axis=0, kind="stable")[:keep]
            best = (J[top, ar], P[top, ar], v[top, ar])
        return best

    def _plan_values(self, X: np.ndarray, P: np.ndarray, L: np.ndarray) -> np.ndarray:
        """J (K,) of the plans P (K, H, m) from X, -inf for a diverging prediction."""
        c = self.config
        with np.errstate(all="ignore"):  # a diverging prediction is just a bad plan
            J = plan_value(self.ms, self.model, c.gamma, X, P, L, c.path_weight, self.penalty, self.frozen)
        return np.where(np.isnan(J), -np.inf, J)

    def act(self, x: np.ndarray) -> np.ndarray:
        x = np.asarray(x, dtype=np.float64)
        single = x.ndim == 1
        X = x.reshape(-1, self.env.n_states)
        K = X.shape[0]
        if self._K != K:  # act without reset (or on another batch): start fresh episodes here
            self.reset(X)
        c = self.config
        H, m = c.horizon, self.env.n_actions
        if c.adaptive_horizon:
            v_now = np.asarray(self.model.value(X), dtype=np.float64).reshape(K)
            if self._v_prev is not None:
                rising = v_now >= self._v_prev
                hmin = min(c.min_horizon, H)  # H may be the model's, set after min_horizon <= horizon was checked
                self.horizons = np.where(rising, np.maximum(hmin, self.horizons - 1), H)
            self._v_prev = v_now
        h = self.horizons.copy()
        ar = np.arange(K)
        has_cache = (self.cache_len > 0) & (self.index < self.cache_len)
        # starts: random plans and the shifted cached plan (rows without one: an extra random plan)
        starts = [self._random_plans() for _ in range(c.random_starts)]
        shifted = np.empty((K, H, m))
        for i in range(K):
            if has_cache[i]:
                rem = self.cache[i, self.index[i]:self.cache_len[i]]
                if len(rem) >= H:
                    shifted[i] = rem[:H]
                else:
                    shifted[i, :len(rem)] = rem
                    shifted[i, len(rem):] = rem[-1]
        extra = self._random_plans()  # drawn every step, so each row's stream is its own
        shifted[~has_cache] = extra[~has_cache]
        fresh = np.flatnonzero(~has_cache)  # rows making a first plan
        if c.first_plan == "rollout" and fresh.size:
            shifted[fresh] = self.rollout_plan(X[fresh])
        starts.append(shifted)
        i_shifted = len(starts) - 1
        if c.guide_start and fresh.size:  # rows with a plan to continue: a duplicate of it
            for plan in self.guide_starts(X[fresh], h[fresh]):
                guided = shifted.copy()
                guided[fresh] = plan
                starts.append(guided)
        S = len(starts)
        P0 = np.concatenate(starts, axis=0)  # start-major: row s * K + i
        Xs = np.tile(X, (S, 1))
        Ls = np.tile(h, S)
        N = S * K
        lo = np.broadcast_to(np.tile(self.lo, H), (N, H * m)).copy()
        hi = np.broadcast_to(np.tile(self.hi, H), (N, H * m)).copy()
        beyond = np.repeat(np.arange(H)[None, :] >= Ls[:, None], m, axis=1)  # hold actions beyond L
        flat0 = P0.reshape(N, H * m)
        lo[beyond] = flat0[beyond]
        hi[beyond] = flat0[beyond]
        fg = self._flat_objective(Xs, Ls, H)
        # the shifted cached plan starts with the curvature scaling its optimisation ended with
        warm = np.full(N, np.nan)
        warm[i_shifted * K:(i_shifted + 1) * K] = np.where(has_cache, self._gamma, np.nan)
        max_iter = c.first_iterations if c.first_iterations is not None and fresh.size else c.iterations
        res = maximize_box(fg, flat0, lo, hi, max_iter=max_iter, memory=c.memory,
                           ftol=c.ftol, xtol=c.xtol, gtol=c.gtol, warm=warm if H * m > 16 else None)
        F = np.where(np.isnan(res.f), -np.inf, res.f).reshape(S, K)
        best = np.argmax(F, axis=0)
        v_cand = F[best, ar]
        p_cand = res.u.reshape(S, K, H, m)[best, ar]
        # the cached plan's remaining part, re-evaluated from the current state
        v_cache = np.full(K, -np.inf)
        if has_cache.any():
            rows = np.flatnonzero(has_cache)
            rem = np.zeros((rows.size, H, m))
            Lr = self.cache_len[rows] - self.index[rows]
            for j, i in enumerate(rows):
                rem[j, :Lr[j]] = self.cache[i, self.index[i]:self.cache_len[i]]
            v_cache[rows] = self._plan_values(X[rows], rem, Lr)
        replace = ~has_cache | (v_cand >= v_cache)
        self.cache[replace] = p_cand[replace]
        self.cache_len[replace] = h[replace]
        self.index[replace] = 0
        self.v_made[replace] = v_cand[replace]
        if H * m > 16:
            self._gamma[replace] = res.warm.reshape(S, K)[best, ar][replace]
        u = self.cache[ar, self.index].copy()
        self.index += 1
        self.last_info = {"v_cand": v_cand, "v_cache": v_cache, "replaced": replace, "horizons": h,
                          "iterations": res.iterations.reshape(S, K), "n_calls": res.n_calls,
                          "n_rows": res.n_rows, "starts": S}
        return u[0] if single else u
