"""Can the drone avoid the ground from an evaluation state? A second check, with CasADi + IPOPT.

    python benchmarks/drone_recoverable_ipopt.py [--states 8,17] [--steps 40] [--substeps 10]
        [--starts 8] [overrides ...]

``benchmarks/drone_recoverable.py`` searches plans by direct shooting (L-BFGS-B on a soft minimum
of the heights). This script asks the same question of another solver and of a looser problem,
so that "no plan avoids the ground" does not rest on one local search:

    maximise s  over the actions u_0 .. u_{N-1} and the states x_1 .. x_N
    s.t.  x_{k+1} = RK4(x_k, u_k, dt / substeps)   (the drone's own equations, esrl's sympy model)
          z_k >= s  (k = 1 .. N),   u_k in the action box

Multiple shooting with N = steps x substeps intervals. The actions may change every dt /
substeps, more often than the benchmark's zero-order hold allows: a relaxation, so a best s < 0
here says even more firmly that no benchmark plan avoids the ground within steps x dt seconds.
``--hold`` holds each action for dt instead (the benchmark's own plans, integrated finely). The
crash freeze is left out (the heights stay smooth). The window must reach past the lowest point:
a window that ends while the drone is still falling can only say "stays up so far".

IPOPT is local, so it starts from several plans: full thrust, zero thrust, the recovery guide of
experiment=table5_7_recovery in closed loop, and random plans (states from their rollouts).
Printed per state and start: IPOPT's status, s, and the time; then the best s over the starts.
Numerical evidence from many starts and two solvers, not a proof.
"""
from __future__ import annotations

import argparse
import dataclasses
import time

import numpy as np

from esrl import pipeline

from drone_recoverable import compose, rollout


def casadi_dynamics(env):
    """A casadi Function f(x, u) -> dx/dt from the env's sympy model."""
    import casadi as ca
    import sympy

    xs = sympy.symbols(f"x0:{env.n_states}")
    us = sympy.symbols(f"u0:{env.n_actions}")
    F = env.symbolic_dynamics(list(xs), list(us))
    fn = sympy.lambdify([xs, us], list(F), modules=[{"sin": ca.sin, "cos": ca.cos, "tan": ca.tan,
                                                     "sqrt": ca.sqrt}, "math"])
    x, u = ca.SX.sym("x", env.n_states), ca.SX.sym("u", env.n_actions)
    return ca.Function("f", [x, u], [ca.vertcat(*fn([x[i] for i in range(env.n_states)],
                                                     [u[i] for i in range(env.n_actions)]))])


def rk4(f, x, u, h):
    k1 = f(x, u)
    k2 = f(x + h / 2 * k1, u)
    k3 = f(x + h / 2 * k2, u)
    k4 = f(x + h * k3, u)
    return x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)


def build_nlp(env, f, x0: np.ndarray, n: int, h: float, hold: int = 1):
    """The NLP of the module docstring (casadi Opti), its variables and the solver set up; each
    action is held for ``hold`` of the n intervals."""
    import casadi as ca

    opti = ca.Opti()
    X = opti.variable(env.n_states, n + 1)
    U = opti.variable(env.n_actions, n // hold)
    s = opti.variable()
    opti.minimize(-s)
    opti.subject_to(X[:, 0] == x0)
    xs, us = ca.SX.sym("x", env.n_states), ca.SX.sym("u", env.n_actions)
    step = ca.Function("step", [xs, us], [rk4(f, xs, us, h)])
    for k in range(n):
        opti.subject_to(X[:, k + 1] == step(X[:, k], U[:, k // hold]))
    for k in range(n // hold):
        opti.subject_to(opti.bounded(env.action_low, U[:, k], env.action_high))
    opti.subject_to(X[2, 1:].T >= s)
    opti.solver("ipopt", {"print_time": False, "expand": True}, {"print_level": 0, "max_iter": 500, "tol": 1e-8,
                                                 "sb": "yes"})
    return opti, X, U, s


def initial_plans(env, x0: np.ndarray, n: int, starts: int, recovery: dict, fine_env, rng):
    """(name, actions (n, m)) of the starts: full thrust, zero thrust, the recovery guide in closed
    loop on the fine step, random plans."""
    m = env.n_actions
    full = np.tile(np.r_[env.action_high[0], 0.0, 0.0, 0.0], (n, 1))
    zero = np.zeros((n, m))
    x, guide = x0[None].copy(), []
    for _ in range(n):
        u = np.clip(env.guide_action(x, gains=recovery), env.action_low, env.action_high)
        guide.append(u[0])
        x = fine_env.integrate(x, u)
    plans = [("full thrust", full), ("zero thrust", zero), ("recovery guide", np.array(guide))]
    plans += [(f"random {k}", rng.uniform(env.action_low, env.action_high, size=(n, m)))
              for k in range(max(0, starts - 3))]
    return plans


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--states", default="8,17", help="evaluation state indices, comma-separated")
    ap.add_argument("--steps", type=int, default=40, help="the window, in steps of the benchmark's dt")
    ap.add_argument("--substeps", type=int, default=10, help="RK4 intervals (and action changes) per dt")
    ap.add_argument("--starts", type=int, default=8)
    ap.add_argument("--hold", action="store_true",
                    help="hold each action for dt (the benchmark's zero-order hold) instead of letting it "
                         "change every dt / substeps")
    ap.add_argument("overrides", nargs="*", help="config overrides (default: experiment=table5_7_recovery)")
    a = ap.parse_args()
    p = pipeline.prepare(compose(["experiment=table5_7_recovery", *a.overrides]))
    env = p.env
    recovery = dict(p.deriver.config.guide_gains[-1])
    h = env.config.dt / a.substeps
    fine = env.__class__(dataclasses.replace(env.config, dt=h))
    finer = env.__class__(dataclasses.replace(env.config, dt=h / 10))  # to check IPOPT's plans
    f = casadi_dynamics(env)
    n = a.steps * a.substeps
    rng = np.random.default_rng(0)
    for i in (int(v) for v in a.states.split(",")):
        x0 = p.x0[i]
        hold = a.substeps if a.hold else 1
        opti, X, U, s = build_nlp(env, f, x0, n, h, hold)
        best = -np.inf
        for name, plan in initial_plans(env, x0, n, a.starts, recovery, fine, rng):
            plan = np.repeat(plan[::hold], hold, axis=0)  # (n, m), held
            xs = rollout(fine, x0, plan[None])[:, 0]
            opti.set_initial(U, plan[::hold].T)
            opti.set_initial(X, xs.T)
            opti.set_initial(s, float(xs[1:, 2].min()))
            t0 = time.perf_counter()
            try:
                sol = opti.solve()
                status, val = "solved", float(sol.value(s))
                U_opt = np.repeat(np.array(sol.value(U)).reshape(env.n_actions, -1).T, hold, axis=0)
            except RuntimeError:
                stats = opti.stats()
                status, val, U_opt = stats.get("return_status", "failed"), np.nan, None
            dt_s = time.perf_counter() - t0
            check = np.nan
            if U_opt is not None:  # the plan re-simulated 10 x finer still, to check the NLP's answer
                check = float(rollout(finer, x0, U_opt[None], substeps=10)[1:, 0, 2].min())
                if np.isfinite(check):
                    best = max(best, min(val, check))
            print(f"state {i} start {name:>14}: {status:>22}  s {val:+.4f} m  (re-simulated at dt/"
                  f"{10 * a.substeps}: {check:+.4f} m)  {dt_s:.1f} s", flush=True)
        print(f"state {i}: z0 {x0[2]:.3f} m; best lowest height over {a.steps * env.config.dt:.2f} s: "
              f"{best:+.4f} m ({'no plan found avoids the ground' if best < 0 else 'stays up over this window'})", flush=True)


if __name__ == "__main__":
    main()
