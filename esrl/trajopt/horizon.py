"""Multi-start solves, retries, verification and the outer search over the horizon N (5.2).

Which N is optimal. Reaching the goal exactly at step N and staying there (goal action) costs 0
from then on, so J*(N + 1) <= J*(N): the constrained optimum never gets worse with a longer
horizon, and the return over the evaluation horizon T (the quantity O_t compares) is J*(T).
The outer problem is therefore read as: the *shortest* N whose optimum is (within
``horizon_rel_tol``) as good as the longest allowed one,

    N* = min { N in [horizon_min, horizon_max] : ok(N) and J*(N) <= J*(N_max) + tol },

tol = horizon_rel_tol * |J*(N_max)|. The predicate is monotone in N, so bisection (the thesis'
suggestion) finds N*.

How J*(N_max) is found (continuation in N). A direct multi-start at a long horizon lands in
local minima (for the swing-up at N = 150 every start of a batch ends with extra swings, cost
5600-7000 against the optimum 3753): a long horizon leaves room for them. So the multi-start
runs first at N_0 = ceil(horizon_start * N_max); while no start reaches the goal, N grows by
``horizon_growth`` (these N are remembered as infeasible: the lower end of the bisection
bracket). The first solution is extended to N_max by padding it with the goal-LQR feedback
(``padded_actions``) and re-solving warm-started; J*(N_max) is the better of the two.
The shorter N_0, the closer the first solution is to the direct (minimum-time) path: with
N_0 = 0.5 N_max the pendulum reference of 11 of 50 evaluation states had an extra swing (up to
twice the cost an RSPD policy reached from the same state); N_0 = 0.2 N_max found a cheaper
optimum on 13 of the 50, a worse one on none, and took half the CPU time (infeasible short
horizons are cheap), so 0.2 is the default.

Bisection: its first probe is N_est, where the trajectory enters the goal tolerance for good;
every probe is a solve warm-started from the best solution so far, truncated or padded.
``horizon_search="truncate"`` probes only N_est, ``"none"`` keeps the solution found. The data
samples are the N* transitions; reference returns use the N_max trajectory.

Robustness. A solve counts only with status ``ok`` (converged, goal within ``goal_tol``, state
box respected) *and* a verified true rollout: the controls are re-simulated with ``env.step``
(angle wrapping, rail stops, crash freeze) and the states must match the optimiser's (after
wrapping) to ``verify_tol`` of the state box, and the final state must be at the goal. An
initial state whose starts all fail is retried ``retries`` times with fresh starts (random kinds
and pymoo seeding, twice as many); if it still fails it is reported with its status, never kept.
"""
from __future__ import annotations

import logging
import time
from dataclasses import dataclass, field
from typing import List, Optional

import numpy as np

from esrl.registry import ConfigError
from esrl.trajopt import starts as starts_mod
from esrl.trajopt.ilqr import SolverConfig, solve
from esrl.trajopt.problem import Problem

log = logging.getLogger(__name__)

SEARCHES = ("bisection", "truncate", "none")


@dataclass
class TrajOptConfig:
    """Settings of one trajectory optimisation (shared by the learner and reference returns)."""

    solver: SolverConfig = field(default_factory=SolverConfig)
    #: longest horizon N_max in steps (the pendulum's T_sim / dt = 3 / 0.02)
    horizon_max: int = 150
    horizon_min: int = 1
    #: outer search over N: bisection | truncate | none (see esrl.trajopt.horizon)
    horizon_search: str = "bisection"
    horizon_rel_tol: float = 1e-3
    #: continuation in N: the first multi-start runs at ceil(horizon_start * N_max); if no start
    #: reaches the goal, N grows by horizon_growth (up to N_max); the solution is then extended
    #: to N_max by padding with the goal action (one warm-started solve)
    horizon_start: float = 0.2
    horizon_growth: float = 1.5
    #: starts per initial state, solved together in one batch
    n_starts: int = 8
    starts: list[str] = field(default_factory=lambda: ["zero", "lqr", "bang", "smooth"])
    #: further attempts for an initial state whose starts all failed, with these kinds
    retries: int = 2
    retry_starts: list[str] = field(default_factory=lambda: ["bang", "smooth", "pymoo"])
    #: inner tolerances (``solver.tol`` / ``solver.tol_early``) of the continuation multi-starts
    #: at N < N_max when no horizon search follows (``optimize(search=False)``, the reference
    #: returns): those solutions only seed the N_max solve, which converges with ``solver.tol``,
    #: so polishing them to 1e-7 is wasted (0: the solver's own). With a search they stay strict:
    #: a continuation solution can itself be the N* trajectory
    continuation_tol: float = 1e-5
    continuation_tol_early: float = 1e-4
    #: ``prune_factor`` of those continuation solves (0: ``prune_factor`` itself): only their best
    #: start matters, so a start 1 % above the best finished one is dropped (measured on 250
    #: Sobol pendulum states, 1.01 against session 6's 1.1: no final cost changed by more than
    #: 3.2e-9 relative; the swing-up's N = 68 multi-start needs 34 instead of 71 iterations, and
    #: 71 instead of 108 against 1.5). 1.1 restores session 6's reference returns
    continuation_prune_factor: float = 1.01
    #: ``solver.stall_updates`` of those continuation solves (0: the solver's own): an infeasible
    #: short horizon is given up after this many multiplier updates without progress at a high
    #: penalty instead of raising rho to ``rho_max``
    continuation_stall_updates: int = 2
    #: iteration cap of the horizon probes (short horizons may be infeasible)
    probe_max_iterations: int = 150
    #: a probe stops once its cost exceeds J_ref + tol + probe_cost_margin |J_ref| after a
    #: multiplier update (it could only end worse; a wrong "too short" costs a longer N*)
    probe_cost_margin: float = 0.01
    #: horizons probed per trajectory and bisection round, all in one batch (1: bisection)
    horizon_probes: int = 3
    #: multi-start: stop a start whose cost exceeds prune_factor x the best finished start of the
    #: same initial state (0: never)
    prune_factor: float = 1.5
    #: initial states solved together in one batch (every Python step serves all of them);
    #: 0: automatic, as many as fit ``batch_elements`` (see ``batch_size``)
    batch_states: int = 0
    batch_elements: int = 4_000_000
    #: true re-simulation must match the optimiser's states to this fraction of the state box
    verify_tol: float = 1e-6
    #: state dims whose box is a constraint (None: every non-wrapped dim with finite bounds).
    #: The drone (Table 5.6 preset) constrains only the height and the Euler angles: with its
    #: velocity and rate boxes as constraints most thrown initial states cannot avoid the crash
    state_dims: Optional[List[int]] = None
    #: the optimiser's model includes ``env.post_step`` (rail stops, crash freeze); False leaves
    #: it out (a smooth model: the drone's crash freeze is an absorbing state without gradient);
    #: every trajectory is still verified on the true ``env.step``, so a trajectory that touches
    #: the ground before its end is rejected (model_mismatch)
    model_post_step: bool = True

    def __post_init__(self) -> None:
        if isinstance(self.solver, dict):
            self.solver = SolverConfig(**self.solver)
        for name in ("horizon_max", "horizon_min", "n_starts", "probe_max_iterations", "horizon_probes",
                     "batch_elements"):
            v = getattr(self, name)
            if isinstance(v, bool) or int(v) != v or v < 1:
                raise ConfigError(f"{name} = {v} is invalid: must be an integer >= 1")
        if self.horizon_min > self.horizon_max:
            raise ConfigError(f"horizon_min = {self.horizon_min} exceeds horizon_max = {self.horizon_max}")
        if self.horizon_search not in SEARCHES:
            raise ConfigError(f"horizon_search = {self.horizon_search!r} is invalid; valid: {', '.join(SEARCHES)}")
        if not (0 < self.horizon_start <= 1):
            raise ConfigError(f"horizon_start = {self.horizon_start} is invalid: must be in (0, 1]")
        if not (self.horizon_growth > 1):
            raise ConfigError(f"horizon_growth = {self.horizon_growth} is invalid: must be > 1")
        if not (self.horizon_rel_tol >= 0):
            raise ConfigError(f"horizon_rel_tol = {self.horizon_rel_tol} is invalid: must be >= 0")
        if isinstance(self.retries, bool) or int(self.retries) != self.retries or self.retries < 0:
            raise ConfigError(f"retries = {self.retries} is invalid: must be an integer >= 0")
        if isinstance(self.batch_states, bool) or int(self.batch_states) != self.batch_states or self.batch_states < 0:
            raise ConfigError(f"batch_states = {self.batch_states} is invalid: an integer >= 1, or 0 (automatic)")
        if not (self.continuation_tol >= 0 and self.continuation_tol_early >= 0):
            raise ConfigError(f"continuation_tol = {self.continuation_tol} / continuation_tol_early = "
                              f"{self.continuation_tol_early} are invalid: must be >= 0 (0: the solver's own)")
        if not (self.continuation_prune_factor == 0 or self.continuation_prune_factor >= 1):
            raise ConfigError(f"continuation_prune_factor = {self.continuation_prune_factor} is invalid: "
                              f"0 (prune_factor's own) or >= 1")
        v = self.continuation_stall_updates
        if isinstance(v, bool) or int(v) != v or v < 0:
            raise ConfigError(f"continuation_stall_updates = {v} is invalid: an integer >= 0 (0: the solver's own)")
        if not (self.probe_cost_margin >= 0):
            raise ConfigError(f"probe_cost_margin = {self.probe_cost_margin} is invalid: must be >= 0")
        if not (self.prune_factor == 0 or self.prune_factor >= 1):
            raise ConfigError(f"prune_factor = {self.prune_factor} is invalid: 0 (off) or >= 1")
        if not (self.verify_tol > 0):
            raise ConfigError(f"verify_tol = {self.verify_tol} is invalid: must be > 0")
        if self.state_dims is not None:
            dims = [int(d) for d in self.state_dims]
            if any(d < 0 for d in dims):
                raise ConfigError(f"state_dims = {list(self.state_dims)} is invalid: non-negative state indices")
            self.state_dims = dims
        self.starts = starts_mod.check_kinds(self.starts)
        self.retry_starts = starts_mod.check_kinds(self.retry_starts)


def make_problem(env, N: int, cfg: TrajOptConfig) -> Problem:
    """Problem (5.2) of ``env`` at horizon N with the constraint and model settings of ``cfg``."""
    return Problem(env, N, convexify=cfg.solver.convexify, state_dims=cfg.state_dims,
                   post_step=cfg.model_post_step, kernel=cfg.solver.kernel)


@dataclass
class Trajectory:
    """One optimised trajectory: true (verified) states, optimal actions, rewards, status."""

    x0: np.ndarray  # (n,)
    states: np.ndarray  # (N+1, n) optimal states (angles wrapped)
    next_states: np.ndarray  # (N, n) env.step(states[k], actions[k]) (true one-step successors)
    actions: np.ndarray  # (N, m)
    rewards: np.ndarray  # (N,) rho(x_k, u_k, x_{k+1})
    status: str  # "ok" or the failure reason
    horizon: int
    cost: float  # -sum(rewards)
    solves: int = 0  # multi-start batches + probes
    probes: list = field(default_factory=list)  # (N, status, cost) of the horizon search
    runtime_s: float = 0.0

    @property
    def ok(self) -> bool:
        return self.status == "ok"


def verify(env, x0: np.ndarray, U: np.ndarray, X_opt: np.ndarray, cfg: TrajOptConfig, problem: Problem):
    """Check the optimiser's trajectory against the true env, one step at a time.

    Every transition is re-simulated with ``env.step`` (angle wrapping, rail stops, crash freeze)
    from the optimiser's (wrapped) state: x+_k = env.step(x_k, u_k) must match x_{k+1} to
    ``verify_tol`` of the state box (one-step checks: an open-loop replay of an unstable
    system, e.g. the pendulum held upright, amplifies rounding errors exponentially). The final
    state must be at the goal. Returns (states (N+1, n) wrapped, next states (N, n) = the true
    one-step successors, rewards (N,) on the true transitions, status)."""
    X = problem.wrap_states(X_opt)
    if not np.all(np.isfinite(X)):
        return X, X[1:], np.full(len(U), np.nan), "nonfinite"
    Xn = env.step(X[:-1], U)
    r = np.asarray(env.reward(X[:-1], U, Xn), dtype=np.float64)
    dev = np.abs(env.state_difference(Xn, X[1:]) / problem.span).max() if len(U) else 0.0
    if not np.isfinite(dev) or not np.all(np.isfinite(r)):
        return X, Xn, r, "nonfinite"
    if dev > cfg.verify_tol:
        return X, Xn, r, "model_mismatch"
    if np.abs(problem.goal_residual(X[-1])).max() > cfg.solver.goal_tol:
        return X, Xn, r, "goal_not_reached"
    return X, Xn, r, "ok"


def end_at_goal_freeze(env, problem: Problem, U: np.ndarray, X: np.ndarray, cfg: TrajOptConfig):
    """(U, X) of the optimiser, ended early where the true env freezes at the goal: if some x_k,
    0 < k < N, is frozen (``env.frozen``: the drone on the ground) and within ``goal_tol`` of the
    goal, the true trajectory stays there, so it reaches the goal at step k: returns
    (U[:k], X[:k+1]). Otherwise unchanged (``verify`` then judges every transition)."""
    from esrl.envs.base import Env

    if type(env).frozen is Env.frozen or len(U) < 2:
        return U, X
    fr = np.nonzero(np.asarray(env.frozen(problem.wrap_states(X[1:-1]))))[0]
    if not len(fr):
        return U, X
    k = int(fr[0]) + 1
    if np.abs(problem.goal_residual(X[k])).max() <= cfg.solver.goal_tol:
        return U[:k], X[:k + 1]
    return U, X


def _entry_index(problem: Problem, X: np.ndarray, tol: float) -> int:
    """First k after which every state is within ``tol`` of the goal (scaled, inf-norm)."""
    h = np.abs(problem.goal_residual(X)).max(axis=1) <= tol
    bad = np.nonzero(~h)[0]
    return 0 if not len(bad) else int(bad[-1]) + 1


def multi_start(env, x0s: np.ndarray, N: int, cfg: TrajOptConfig, rng: np.random.Generator,
                kinds=None, n_starts: int | None = None, include_zero: bool = True):
    """Solve every x0 with ``n_starts`` starts in one batch; best ok start per x0.

    Returns (best (K,) list of (X, U, cost) or None, statuses (K,) of the best / first start)."""
    x0s = np.atleast_2d(np.asarray(x0s, dtype=np.float64))
    K = len(x0s)
    S = int(n_starts or cfg.n_starts)
    kinds = kinds or cfg.starts
    problem = make_problem(env, N, cfg)
    # the lqr starts of all states in one batched rollout
    lqr = (starts_mod.lqr_rollouts(env, problem, x0s, N) if starts_mod.lqr_start_used(env, S, kinds, include_zero)
           else [None] * K)
    U0 = np.concatenate([starts_mod.initial_guesses(env, N, S, kinds, rng, problem=problem, x0=x,
                                                    include_zero=include_zero, lqr=lq) for x, lq in zip(x0s, lqr)])
    X0 = np.repeat(x0s, S, axis=0)
    group = np.repeat(np.arange(K), S)
    res = solve(problem, X0, U0, cfg.solver, group=group, prune_factor=cfg.prune_factor or None)
    best, statuses = [], []
    for i in range(K):
        sl = slice(i * S, (i + 1) * S)
        st = res.status[sl]
        cost = np.where(st == "ok", res.cost[sl], np.inf)
        if np.isfinite(cost).any():
            j = int(np.argmin(cost))
            best.append((res.X[sl][j], res.U[sl][j], float(res.cost[sl][j])))
            statuses.append("ok")
        else:
            best.append(None)
            # most informative failure: the one closest to the goal
            j = int(np.argmin(res.goal_error[sl]))
            statuses.append(str(st[j]))
        log.debug("trajopt: x0 %s N %d starts %s costs %s", np.round(x0s[i], 4).tolist(), N,
                  st.tolist(), np.round(res.cost[sl], 3).tolist())
    return best, statuses, problem


def solve_states(env, x0s: np.ndarray, N: int, cfg: TrajOptConfig, rng: np.random.Generator,
                 retries: int | None = None):
    """Multi-start + retries + verification at a fixed horizon N. List of Trajectory (one per x0)."""
    retries = cfg.retries if retries is None else int(retries)
    x0s = np.atleast_2d(np.asarray(x0s, dtype=np.float64))
    K = len(x0s)
    t0 = time.perf_counter()
    out: list[Trajectory | None] = [None] * K
    todo = list(range(K))
    solves = np.zeros(K, dtype=int)
    last_status = ["not_solved"] * K
    for attempt in range(retries + 1):
        if not todo:
            break
        kinds = cfg.starts if attempt == 0 else cfg.retry_starts
        S = cfg.n_starts if attempt == 0 else 2 * cfg.n_starts
        best, statuses, problem = multi_start(env, x0s[todo], N, cfg, rng, kinds=kinds, n_starts=S,
                                              include_zero=attempt == 0)
        still = []
        for j, i in enumerate(todo):
            solves[i] += 1
            if best[j] is None:
                last_status[i] = statuses[j]
                still.append(i)
                continue
            X, U, cost = best[j]
            U, X = end_at_goal_freeze(env, problem, U, X, cfg)
            Xt, Xn, r, vst = verify(env, x0s[i], U, X, cfg, problem)
            if vst != "ok":
                last_status[i] = vst
                still.append(i)
                continue
            out[i] = Trajectory(x0=x0s[i].copy(), states=Xt, next_states=Xn, actions=U.copy(), rewards=r, status="ok",
                                horizon=len(U), cost=float(-r.sum()), solves=int(solves[i]))
        if still and attempt < retries:
            log.info("trajopt: %d of %d initial states failed at N = %d (%s); retrying with new starts",
                     len(still), len(todo), N, ", ".join(last_status[i] for i in still))
        todo = still
    for i in todo:
        (log.warning if retries else log.debug)("trajopt: initial state %s failed after %d attempts (%s)", np.round(x0s[i], 5).tolist(),
                    solves[i], last_status[i])
        out[i] = Trajectory(x0=x0s[i].copy(), states=np.zeros((0, env.n_states)),
                            next_states=np.zeros((0, env.n_states)),
                            actions=np.zeros((0, env.n_actions)), rewards=np.zeros(0), status=last_status[i],
                            horizon=N, cost=float("nan"), solves=int(solves[i]))
    dt = (time.perf_counter() - t0) / max(K, 1)
    for t in out:
        t.runtime_s = dt
    return out


def padded_actions(env, problem: Problem, x0: np.ndarray, U: np.ndarray, N: int) -> np.ndarray:
    """``U`` continued to N steps by the goal LQR feedback (see ``starts.lqr_rollout``)."""
    return starts_mod.lqr_rollout(env, problem, x0, N, U)


def padded_actions_batch(env, problem: Problem, x0s: np.ndarray, Us, Ns) -> list[np.ndarray]:
    """``padded_actions`` of several jobs (x0, U, N), the LQR continuations batched."""
    Ns = [int(N) for N in Ns]
    if not Ns:
        return []
    full = starts_mod.lqr_rollouts(env, problem, x0s, max(Ns), Us)
    return [full[j, :N] for j, N in enumerate(Ns)]


def warm_solves(env, x0s: np.ndarray, U_refs, Ns, cfg: TrajOptConfig, solver: SolverConfig | None = None,
                cost_caps=None) -> list[tuple[Trajectory | None, str]]:
    """Warm-started solves of several (x0, horizon N) jobs in one batch (per-trajectory horizons):
    job j starts from ``U_refs[j]`` truncated, or padded by the goal LQR feedback, to ``Ns[j]``
    steps. ``cost_caps[j]``: stop a job early once its cost exceeds the cap (see ``solve``).
    Returns one (verified Trajectory or None, status) per job."""
    x0s = np.atleast_2d(np.asarray(x0s, dtype=np.float64))
    Ns = [int(N) for N in Ns]
    if not Ns:
        return []
    N_max = max(Ns)
    problem = make_problem(env, N_max, cfg)
    ug = starts_mod.zero_guess(env, N_max)
    U0 = np.empty((len(Ns), N_max, env.n_actions))
    for j, (U_pad, N) in enumerate(zip(padded_actions_batch(env, problem, x0s, U_refs, Ns), Ns)):
        U0[j] = ug
        U0[j, :N] = U_pad
    caps = None if cost_caps is None else np.asarray(cost_caps, dtype=np.float64)
    res = solve(problem, x0s, U0, solver or cfg.solver, horizons=np.asarray(Ns), cost_cap=caps)
    out = []
    for j, (x0, N) in enumerate(zip(x0s, Ns)):
        status = str(res.status[j])
        if status != "ok":
            out.append((None, status))
            continue
        U, X = end_at_goal_freeze(env, problem, res.U[j, :N], res.X[j, :N + 1], cfg)
        Xt, Xn, r, status = verify(env, x0, U, X, cfg, problem)
        if status != "ok":
            out.append((None, status))
            continue
        out.append((Trajectory(x0=x0.copy(), states=Xt, next_states=Xn, actions=U.copy(), rewards=r, status="ok",
                               horizon=len(U), cost=float(-r.sum())), "ok"))
    return out


def warm_solve(env, x0: np.ndarray, U_ref: np.ndarray, N: int, cfg: TrajOptConfig,
               solver: SolverConfig | None = None) -> tuple[Trajectory | None, str]:
    """One solve at horizon N from ``U_ref`` truncated, or padded by the goal LQR feedback."""
    return warm_solves(env, np.asarray(x0)[None], [U_ref], [N], cfg, solver)[0]


def _probe_points(lo: int, hi: int, k: int) -> list[int]:
    """Up to k horizons strictly inside (lo, hi), evenly spaced (k = 1: the bisection midpoint)."""
    pts = sorted({lo + ((hi - lo) * j) // (k + 1) for j in range(1, k + 1)} - {lo, hi})
    return pts or ([(lo + hi) // 2] if hi - lo > 1 else [])


def search_horizons(env, trajs: list[Trajectory], cfg: TrajOptConfig, J_refs=None, los=None) -> list[Trajectory]:
    """Outer problem over N for solved trajectories (see the module docstring), all of them in
    one batch: for each, the shortest N in (lo, traj.horizon] whose optimum costs at most
    J_ref + tol (J_ref: the N_max optimum). Every round probes, for every trajectory whose
    bracket is still open, ``horizon_probes`` horizons inside it (first round: N_est) with one
    batched solve (per-trajectory horizons), each warm-started from that trajectory's best
    solution so far; a probe stops early once its cost exceeds J_ref + tol (``cost_cap``)."""
    K = len(trajs)
    J_refs = [t.cost for t in trajs] if J_refs is None else [float(j) for j in J_refs]
    los = [cfg.horizon_min - 1] * K if los is None else [int(v) for v in los]
    t0 = time.perf_counter()
    probe_cfg = SolverConfig(**{**cfg.solver.__dict__, "max_iterations": cfg.probe_max_iterations})
    best = list(trajs)
    probes = [list(t.probes) for t in trajs]
    lo = list(los)
    hi = [t.horizon for t in trajs]
    tol = [cfg.horizon_rel_tol * abs(J) + 1e-12 for J in J_refs]
    open_ = [t.ok and cfg.horizon_search != "none" for t in trajs]
    problem = make_problem(env, max([t.horizon for t in trajs] + [1]), cfg)
    first = True
    while True:
        jobs: list[tuple[int, int]] = []
        for i in range(K):
            if not open_[i]:
                continue
            if first:
                N_est = max(lo[i] + 1, _entry_index(problem, trajs[i].states, cfg.solver.goal_tol))
                if N_est < hi[i]:
                    jobs.append((i, N_est))
                elif cfg.horizon_search == "truncate":
                    open_[i] = False
            elif hi[i] - lo[i] > 1:
                jobs.extend((i, N) for N in _probe_points(lo[i], hi[i], cfg.horizon_probes))
            else:
                open_[i] = False
        if not first and not jobs:
            break
        if jobs:
            idx = [i for i, _ in jobs]
            caps = [J_refs[i] + tol[i] + cfg.probe_cost_margin * abs(J_refs[i]) for i in idx]
            res = warm_solves(env, np.array([trajs[i].x0 for i in idx]), [best[i].actions for i in idx],
                              [N for _, N in jobs], cfg, probe_cfg, cost_caps=caps)
            verdict: dict[int, list[tuple[int, bool]]] = {}
            for (i, N), (t, status) in zip(jobs, res):
                good = t is not None and t.cost <= J_refs[i] + tol[i]
                probes[i].append((N, status, float(t.cost) if t is not None else float("nan")))
                verdict.setdefault(i, []).append((N, good))
                if good and t.horizon < best[i].horizon:
                    best[i] = t
            for i, vs in verdict.items():
                goods = [N for N, g in vs if g]
                if goods:
                    hi[i] = min(hi[i], min(goods))
                bads = [N for N, g in vs if not g and N < hi[i]]
                if bads:
                    lo[i] = max(lo[i], max(bads))
                if first and cfg.horizon_search == "truncate":
                    open_[i] = False
        if cfg.horizon_search != "bisection":
            break
        first = False
    dt = (time.perf_counter() - t0) / max(K, 1)
    out = []
    for i in range(K):
        o = best[i]
        if trajs[i].ok and cfg.horizon_search != "none":
            o.probes = probes[i]
            o.solves = trajs[i].solves + len(probes[i])
            o.runtime_s = trajs[i].runtime_s + dt
        out.append(o)
    return out


def search_horizon(env, traj: Trajectory, cfg: TrajOptConfig, J_ref: float | None = None,
                   lo: int | None = None) -> Trajectory:
    """``search_horizons`` for one trajectory."""
    return search_horizons(env, [traj], cfg, None if J_ref is None else [J_ref], None if lo is None else [lo])[0]


def batch_size(env, cfg: TrajOptConfig, horizon: int | None = None) -> int:
    """Initial states per batch: ``batch_states``, or (0) as many as keep the largest per-step
    arrays (starts x N x n x (n + m) doubles: the gains and Jacobians of a batch) within
    ``batch_elements``, between 1 and 48 (pendulum and magman 48, drone 8)."""
    if cfg.batch_states:
        return int(cfg.batch_states)
    N = int(horizon or cfg.horizon_max)
    per_state = max(1, cfg.n_starts * N * env.n_states * (env.n_states + env.n_actions))
    return int(min(48, max(1, cfg.batch_elements // per_state)))


def continuation_config(cfg: TrajOptConfig) -> TrajOptConfig:
    """``cfg`` with the looser inner tolerances of the continuation solves (see TrajOptConfig)."""
    import dataclasses

    kw = {}
    if cfg.continuation_tol > 0:
        kw["tol"] = max(cfg.solver.tol, cfg.continuation_tol)
    if cfg.continuation_tol_early > 0:
        kw["tol_early"] = max(cfg.solver.tol_early, cfg.continuation_tol_early)
    if cfg.continuation_stall_updates > 0:
        kw["stall_updates"] = cfg.continuation_stall_updates
    out = dataclasses.replace(cfg, solver=dataclasses.replace(cfg.solver, **kw)) if kw else cfg
    if cfg.continuation_prune_factor > 0:
        out = dataclasses.replace(out, prune_factor=cfg.continuation_prune_factor)
    return out


def optimize(env, x0s: np.ndarray, cfg: TrajOptConfig, rng: np.random.Generator,
             horizon: int | None = None, search: bool = True) -> list[Trajectory]:
    """Optimal trajectories from every x0 (batches of ``batch_states``).

    Continuation in N: multi-start at N_0 = ceil(horizon_start * N_max), growing N by
    ``horizon_growth`` while no start reaches the goal (retries only at N_max); the first
    solution is extended to N_max (padded with the goal action, warm-started) to get J*(N_max).
    With ``search`` the horizon search then returns the N* trajectory (the data samples);
    without, the N_max trajectory (reference returns over the evaluation horizon).
    The extensions and the horizon probes of all states of a batch are solved together.
    Failures are returned with their status."""
    N_max = int(horizon or cfg.horizon_max)
    x0s = np.atleast_2d(np.asarray(x0s, dtype=np.float64))
    out: list[Trajectory] = []
    cont_cfg = cfg if search else continuation_config(cfg)
    bs = batch_size(env, cfg, N_max)
    # equal batches (a small last batch would cost about as many Python steps as a full one)
    n_batches = max(1, int(round(len(x0s) / bs)))
    bs = max(1, int(np.ceil(len(x0s) / n_batches)))
    for b0 in range(0, len(x0s), bs):
        xb = x0s[b0:b0 + bs]
        K = len(xb)
        sol: list[Trajectory | None] = [None] * K
        lo = [cfg.horizon_min - 1] * K
        todo = list(range(K))
        N = max(cfg.horizon_min, min(N_max, int(np.ceil(cfg.horizon_start * N_max))))
        while todo:
            res = solve_states(env, xb[todo], N, cfg if N == N_max else cont_cfg, rng,
                               retries=None if N == N_max else 0)
            still = []
            for i, t in zip(todo, res):
                if t.ok:
                    sol[i] = t
                else:
                    lo[i] = N
                    still.append(i)
                    if N == N_max:
                        sol[i] = t
            todo = still
            if N == N_max:
                break
            N = min(N_max, int(np.ceil(N * cfg.horizon_growth)))
        # extensions to N_max, all in one batch
        t_max = list(sol)
        ext_i = [i for i in range(K) if sol[i].ok and sol[i].horizon < N_max]
        ext = warm_solves(env, np.array([sol[i].x0 for i in ext_i]).reshape(-1, env.n_states),
                          [sol[i].actions for i in ext_i], [N_max] * len(ext_i), cfg)
        for i, (e, status) in zip(ext_i, ext):
            t = sol[i]
            if e is not None and e.cost <= t.cost + cfg.horizon_rel_tol * abs(t.cost) + 1e-9:
                e.solves, e.runtime_s = t.solves + 1, t.runtime_s
                t_max[i] = e
            else:
                log.debug("trajopt: extension to N_max = %d: %s; keeping N = %d", N_max, status, t.horizon)
        if not search:
            for i in range(K):
                t = t_max[i]
                if t.ok and t.horizon != N_max:  # the extension failed: pad the true rollout
                    t = _padded(env, t, N_max, cfg)
                out.append(t)
            continue
        starts = [sol[i] if (not sol[i].ok or sol[i].horizon <= t_max[i].horizon) else t_max[i] for i in range(K)]
        J_refs = [min(t_max[i].cost, sol[i].cost) if sol[i].ok else float("nan") for i in range(K)]
        out.extend(search_horizons(env, starts, cfg, J_refs=J_refs, los=lo))
    return out


def _padded(env, t: Trajectory, N: int, cfg: TrajOptConfig) -> Trajectory:
    """A shorter trajectory continued with the goal action (true rollout), status re-checked."""
    problem = make_problem(env, N, cfg)
    if hasattr(env, "guide_action"):
        # continued by the env's guide controller on the true env (the drone: holds the goal
        # point and settles on the ground there; the goal action, zero thrust, would let a
        # drone a millimetre above the ground fall onto it too fast)
        X = np.empty((N + 1, env.n_states))
        X[:t.horizon + 1] = t.states
        U = np.empty((N, env.n_actions))
        U[:t.horizon] = t.actions
        for k in range(t.horizon, N):
            U[k] = np.clip(env.guide_action(X[k][None])[0], problem.u_low, problem.u_high)
            X[k + 1] = env.step(X[k][None], U[k][None])[0]
        Xt, Xn, r, status = verify(env, t.x0, U, X, cfg, problem)
        return Trajectory(x0=t.x0.copy(), states=Xt, next_states=Xn, actions=U, rewards=r, status=status,
                          horizon=N, cost=float(-r.sum()), solves=t.solves, runtime_s=t.runtime_s)
    U = padded_actions(env, problem, t.x0, t.actions, N)
    if cfg.model_post_step:
        X = problem.rollout(t.x0[None], U[None])[0]
    else:  # the model lacks post_step (a frozen drone would move in it): replay on the env
        X = np.empty((N + 1, env.n_states))
        X[0] = t.x0
        for k in range(N):
            X[k + 1] = env.step(X[k][None], U[k][None])[0]
    Xt, Xn, r, status = verify(env, t.x0, U, X, cfg, problem)
    return Trajectory(x0=t.x0.copy(), states=Xt, next_states=Xn, actions=U, rewards=r, status=status, horizon=N,
                      cost=float(-r.sum()), solves=t.solves, runtime_s=t.runtime_s)
