"""esrl.trajopt (multi-start box-iLQR) against CasADi + IPOPT on the chapter 5 pendulum swing-up.

Problem (both solvers): pendulum, dt = 0.02, chapter 5 reward (pendulum_ch5: pseudo-Huber,
cos on the angle, q = [100, 1], r = [0.1]), the same RK4 step (one substep), the same horizon N
(default 150 = T_sim / dt), |u| <= 2, |alpha_dot| <= 30, terminal condition x_N = goal.
CasADi: multiple shooting of the identical discrete dynamics (SX, nlpsol "ipopt", IPOPT
defaults), terminal condition sin(alpha_N) = 0, cos(alpha_N) >= 0, alpha_dot_N = 0 (the goal up
to full turns, as esrl's wrapped goal residual), naive initial guesses: zero controls with the
states constant at x0 ("const") or linearly interpolated to the nearest upright angle ("lin").
IPOPT succeeds when it reports Solve_Succeeded / Solved_To_Acceptable_Level and the terminal
residual is < 1e-6; esrl when its status is ok (goal within goal_tol = 1e-3 of the box, verified
with env.step).

TARGETS: esrl cost within 1 % of IPOPT's (or better), esrl time no worse than IPOPT's, success
from 50 quasi-random initial states where IPOPT from the naive guess fails on some.

Times, like with like: one-off setup is excluded on both sides (CasADi's nlpsol build, printed;
esrl's sympy compilation, a warm-up solve). IPOPT: ``time.process_time`` / ``perf_counter``
around each solve, per state (median and mean over the 50, and the mean over its successes);
esrl: around ``optimize`` of all 50 states (starts, continuation in N, extension to N, retries,
verification), divided by 50.

Run:  python benchmarks/bench_trajopt.py [--n-states 50] [--horizon 150] [--seed 0] [--kernel auto]
(casadi is a benchmark-only dependency: pip install casadi). Figures are provisional on a shared
machine: the load average is printed. ``--kernel numpy`` runs the numpy per-step passes instead of
the compiled numba kernels (esrl.trajopt.kernels; the same numbers bit for bit); their one-off
compilation is part of the warm-up and printed, like CasADi's build.

Drone mode (no IPOPT): the sampler of Table 5.6 (env=drone, reward drone_ch5, dt 0.01, the
learner and trajopt settings of conf/bench/table5_6/drone.yaml composed by Hydra, N_max = 300,
horizon search on) on the first K points of the learner's scrambled Sobol sequence (seed 0),
optimised as ``collect`` does (batches of ``batch_size`` states):

    python benchmarks/bench_trajopt.py --drone [--n-states 8] [--batch-states 0] [--sample]

prints per batch the wall and CPU time per state, the success count, the horizons and costs,
``uptime`` before and after; ``--sample`` instead runs the whole sampling stage of Table 5.6
(``learner.learn``: the minimum train / test samples and trajectories) and prints its total.
Extra Hydra overrides after ``--``, e.g. ``-- learner.trajopt.horizon_search=truncate``.
"""
from __future__ import annotations

import argparse
import json
import os
import statistics
import time

import numpy as np

import esrl
from esrl.trajopt import SolverConfig, TrajOptConfig, optimize
from esrl.trajopt.horizon import batch_size
from esrl.trajopt.sampler import quasi_random_states

CH5 = dict(name="pseudo_huber", on="state", q=[100.0, 1.0], r=[0.1], scale=1.0, cos_dims=[0])


def make_env():
    return esrl.make("env", "pendulum", dt=0.02, reward=CH5)


class Ipopt:
    """Multiple shooting of the esrl pendulum's RK4 step in CasADi; one nlpsol per horizon."""

    def __init__(self, env, N: int):
        import casadi as ca

        self.ca = ca
        c = env.config
        a = c.m * c.g * c.l / c.J
        d = (c.b + c.K ** 2 / c.R) / c.J
        kk = c.K / (c.R * c.J)
        h = env.dt

        def F(x, u):
            return ca.vertcat(x[1], a * ca.sin(x[0]) - d * x[1] + kk * u[0])

        def step(x, u):
            k1 = F(x, u)
            k2 = F(x + h / 2 * k1, u)
            k3 = F(x + h / 2 * k2, u)
            k4 = F(x + h * k3, u)
            return x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)

        def P(z):
            return ca.sqrt(1 + z ** 2) - 1

        q, r = CH5["q"], CH5["r"]
        X = ca.SX.sym("X", 2, N + 1)
        U = ca.SX.sym("U", 1, N)
        x0 = ca.SX.sym("x0", 2)
        J = 0
        g = [X[:, 0] - x0]
        for k in range(N):
            J += q[0] * P(ca.cos(X[0, k]) - 1) + q[1] * P(X[1, k]) + r[0] * P(U[0, k])
            g.append(X[:, k + 1] - step(X[:, k], U[:, k]))
        g += [ca.sin(X[0, N]), X[1, N], ca.cos(X[0, N])]
        self.n_eq = 2 * (N + 1) + 2
        z = ca.vertcat(ca.vec(X), ca.vec(U))
        t0 = time.perf_counter()
        self.solver = ca.nlpsol("pend", "ipopt", {"x": z, "f": J, "g": ca.vertcat(*g), "p": x0},
                                {"print_time": False, "ipopt": {"print_level": 0, "sb": "yes"}})
        self.build_s = time.perf_counter() - t0
        self.N = N
        self.lbx = np.r_[np.tile([-np.inf, -30.0], N + 1), -2.0 * np.ones(N)]
        self.ubx = np.r_[np.tile([np.inf, 30.0], N + 1), 2.0 * np.ones(N)]
        self.lbg = np.r_[np.zeros(self.n_eq), 0.0]
        self.ubg = np.r_[np.zeros(self.n_eq), np.inf]

    def solve(self, x0, init: str):
        N = self.N
        x0 = np.asarray(x0, dtype=np.float64)
        if init == "const":
            Xg = np.tile(x0[:, None], (1, N + 1))
        else:
            target = np.array([2 * np.pi * np.round(x0[0] / (2 * np.pi)), 0.0])
            Xg = np.linspace(x0, target, N + 1).T
        zg = np.r_[Xg.T.ravel(), np.zeros(N)]
        t0, c0 = time.perf_counter(), time.process_time()
        out = self.solver(x0=zg, p=x0, lbx=self.lbx, ubx=self.ubx, lbg=self.lbg, ubg=self.ubg)
        dt, cpu = time.perf_counter() - t0, time.process_time() - c0
        st = self.solver.stats()
        z = np.asarray(out["x"]).ravel()
        X = z[:2 * (N + 1)].reshape(N + 1, 2)
        res = max(abs(np.sin(X[-1, 0])), abs(X[-1, 1]), max(0.0, -np.cos(X[-1, 0])))
        ok = st["return_status"] in ("Solve_Succeeded", "Solved_To_Acceptable_Level") and res < 1e-6
        return {"ok": bool(ok), "cost": float(out["f"]), "time": dt, "cpu": cpu, "iters": int(st["iter_count"]),
                "status": st["return_status"]}


def run_esrl(env, x0s, N, cfg, seed):
    """(rows, wall time, CPU time of this process) of optimize over all x0s."""
    t0, c0 = time.perf_counter(), time.process_time()
    trajs = optimize(env, x0s, cfg, np.random.default_rng(seed), horizon=N, search=False)
    total, cpu = time.perf_counter() - t0, time.process_time() - c0
    return [{"ok": t.ok, "cost": float(t.cost) if t.ok else float("nan"), "status": t.status} for t in trajs], total, cpu


def summarize(rows, key="cost"):
    vals = [r[key] for r in rows if r["ok"]]
    return statistics.median(vals) if vals else float("nan")


def uptime() -> str:
    import subprocess

    try:
        return subprocess.run(["uptime"], capture_output=True, text=True, check=False).stdout.strip()
    except OSError:
        return f"load {os.getloadavg()}"


def drone_learner(overrides=()):
    """(env, learner) of the Table 5.6 drone preset, composed like ``python -m esrl``."""
    from hydra import compose, initialize_config_module

    from esrl import registry
    from esrl.schema import register_schema

    register_schema()
    registry.load_all_plugins()
    with initialize_config_module(config_module="esrl.conf", version_base="1.3"):
        cfg = compose("config", overrides=["bench=table5_6/drone", "combo=ch5/esrl", *overrides])
    env = registry.make_from_config("env", cfg.env)
    learner = registry.make_from_config("learner", cfg.learner)
    return env, learner


def main_drone(args, overrides) -> None:
    import logging
    import warnings

    logging.basicConfig(level=logging.WARNING, format="%(asctime)s %(name)s %(message)s")
    logging.getLogger("esrl.trajopt").setLevel(logging.INFO)  # collect's progress lines, failures
    warnings.filterwarnings("ignore", category=RuntimeWarning)  # overflow in diverging line-search rollouts
    env, learner = drone_learner(overrides)
    cfg = learner.trajopt_config(env)
    if args.batch_states:
        import dataclasses

        cfg = dataclasses.replace(cfg, batch_states=args.batch_states)
    print(f"uptime before: {uptime()}")
    print(f"drone: N_max = {cfg.horizon_max}, n_starts = {cfg.n_starts}, state_dims = {cfg.state_dims}, "
          f"model_post_step = {cfg.model_post_step}, search = {cfg.horizon_search}, batch = {batch_size(env, cfg)}")
    # warm-up: compile the sympy functions once (not timed)
    optimize(env, quasi_random_states(env, 1, "sobol", 99), dataclasses_replace(cfg, horizon_max=5, horizon_min=1,
             retries=0, horizon_search="none"), np.random.default_rng(0), search=False)
    if args.sample:
        t0, c0 = time.perf_counter(), time.process_time()
        res = learner.learn(env, seed=0)
        wall, cpu = time.perf_counter() - t0, time.process_time() - c0
        ds = res.info["dataset"]
        print(f"sampling stage of Table 5.6: {ds.summary()}, {ds.meta['initial_states_drawn']} initial states, "
              f"wall {wall:.1f} s ({wall / 60:.1f} min), CPU {cpu:.1f} s")
        print(f"uptime after: {uptime()}")
        return
    X0 = quasi_random_states(env, args.n_states, learner.config.sampler, int(learner.config.seed))
    rng = np.random.default_rng(args.seed)
    t0, c0 = time.perf_counter(), time.process_time()
    bs = batch_size(env, cfg)
    rows = []
    for b0 in range(0, len(X0), bs):
        tb, cb = time.perf_counter(), time.process_time()
        trajs = optimize(env, X0[b0:b0 + bs], cfg, rng)
        wb, cpub = time.perf_counter() - tb, time.process_time() - cb
        for t in trajs:
            rows.append({"ok": t.ok, "status": t.status, "horizon": t.horizon,
                         "cost": float(t.cost), "solves": t.solves, "time_s": wb / len(trajs)})
        print(f"  batch {b0 // bs}: {len(trajs)} states, ok {sum(t.ok for t in trajs)}, wall {wb:.1f} s "
              f"({wb / len(trajs):.1f} s/state), CPU {cpub:.1f} s; statuses "
              f"{[t.status for t in trajs]}, N* {[t.horizon for t in trajs]}, "
              f"cost {[round(float(t.cost), 1) for t in trajs]}", flush=True)
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    K = len(X0)
    ok = [r for r in rows if r["ok"]]
    print(f"drone: {K} Sobol states, success {len(ok)}/{K}, wall {wall:.1f} s = {wall / K:.1f} s per state "
          f"(median over states of their batch's wall time per state: "
          f"{statistics.median(r['time_s'] for r in rows):.1f} s), "
          f"(CPU {cpu / K:.1f} s per state), mean N* {np.mean([r['horizon'] for r in ok]) if ok else float('nan'):.1f}")
    print(f"uptime after: {uptime()}")
    path = os.environ.get("BENCH_TRAJOPT_JSON")
    if path:
        with open(path, "w") as f:
            json.dump({"rows": rows, "wall_s": wall, "cpu_s": cpu, "states": X0.tolist()}, f, indent=1)


def dataclasses_replace(cfg, **kw):
    import dataclasses

    return dataclasses.replace(cfg, **kw)


def main() -> None:
    import sys

    argv = sys.argv[1:]
    overrides = []
    if "--" in argv:
        i = argv.index("--")
        argv, overrides = argv[:i], argv[i + 1:]
    ap = argparse.ArgumentParser()
    ap.add_argument("--drone", action="store_true", help="the Table 5.6 drone sampler (see the docstring)")
    ap.add_argument("--sample", action="store_true", help="with --drone: the whole Table 5.6 sampling stage")
    ap.add_argument("--n-states", type=int, default=50)
    ap.add_argument("--horizon", type=int, default=150)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--n-starts", type=int, default=8)
    ap.add_argument("--kernel", default="auto", choices=["auto", "numba", "numpy"],
                    help="solver.kernel: the per-step passes compiled (numba) or numpy (see esrl.trajopt.kernels)")
    ap.add_argument("--batch-states", type=int, default=TrajOptConfig.batch_states,
                    help="initial states optimised together (default 0: automatic, see trajopt.horizon.batch_size)")
    args = ap.parse_args(argv)
    if args.drone:
        if "--n-states" not in argv:
            args.n_states = 8
        main_drone(args, overrides)
        return
    env = make_env()
    N = args.horizon
    solver = SolverConfig(kernel=args.kernel)
    cfg = TrajOptConfig(horizon_max=N, n_starts=args.n_starts, horizon_search="none",
                        batch_states=args.batch_states, solver=solver)
    print(f"load before: {os.getloadavg()}; solver.kernel = {args.kernel}")
    # warm-up: compile the sympy functions (and the numba kernels) once (not timed)
    c0 = time.process_time()
    optimize(env, np.array([[0.3, 0.0]]), TrajOptConfig(horizon_max=20, n_starts=1, retries=0,
                                                        horizon_search="none", solver=solver),
             np.random.default_rng(0), search=False)
    print(f"esrl warm-up (sympy / numba compilation): {time.process_time() - c0:.2f} CPU-s (not counted)")
    ip = Ipopt(env, N)
    print(f"CasADi nlpsol build: {ip.build_s:.2f} s (not counted)")

    # --- A: swing-up from [pi, 0] -------------------------------------------------------------
    x0 = np.array([np.pi, 0.0])
    e_rows, e_time, e_cpu = run_esrl(env, x0[None], N, cfg, args.seed)
    print(f"\n[A] swing-up from [pi, 0], N = {N}")
    print(f"  esrl     : ok={e_rows[0]['ok']} cost={e_rows[0]['cost']:.3f} time={e_time:.3f} s (cpu {e_cpu:.3f} s)")
    swing = {"esrl": {**e_rows[0], "time": e_time}}
    for init in ("const", "lin"):
        r = ip.solve(x0, init)
        swing[f"ipopt_{init}"] = r
        gap = 100 * (e_rows[0]["cost"] - r["cost"]) / r["cost"]
        print(f"  ipopt {init:5s}: ok={r['ok']} cost={r['cost']:.3f} time={r['time']:.3f} s (cpu {r['cpu']:.3f} s) iters={r['iters']} "
              f"({r['status']}); esrl cost vs this: {gap:+.2f} %")
    print(f"  load: {os.getloadavg()}")

    # --- B: quasi-random initial states -------------------------------------------------------
    K = args.n_states
    X0 = quasi_random_states(env, K, "sobol", args.seed)
    e_rows, e_total, e_cpu = run_esrl(env, X0, N, cfg, args.seed)
    ip_rows = {init: [ip.solve(x, init) for x in X0] for init in ("const", "lin")}
    print(f"\n[B] {K} Sobol initial states in [-pi, pi] x [-30, 30], N = {N}")
    print(f"  esrl       : success {sum(r['ok'] for r in e_rows)}/{K}, median cost {summarize(e_rows):.3f}, "
          f"time {e_total / K:.3f} s per state (cpu {e_cpu / K:.3f}; total {e_total:.1f} s, batches of {batch_size(env, cfg, N)})")
    for init, rows in ip_rows.items():
        times = [r["time"] for r in rows]
        both = [(e["cost"], r["cost"]) for e, r in zip(e_rows, rows) if e["ok"] and r["ok"]]
        within = sum(ec <= 1.01 * ic for ec, ic in both)
        better = sum(ec < 0.99 * ic for ec, ic in both)
        print(f"  ipopt {init:5s}: success {sum(r['ok'] for r in rows)}/{K}, median cost {summarize(rows):.3f}, "
              f"median time {statistics.median(times):.3f} s (mean {statistics.mean(times):.3f}, "
              f"cpu median {statistics.median(r['cpu'] for r in rows):.3f}, mean {statistics.mean(r['cpu'] for r in rows):.3f}, "
              f"mean over its successes {statistics.mean([r['cpu'] for r in rows if r['ok']] or [float('nan')]):.3f}); "
              f"where both succeed ({len(both)}): esrl within 1 % on {within}, >1 % better on {better}")
    print(f"  load after: {os.getloadavg()}")
    out = {"swing_up": swing, "states": X0.tolist(), "esrl": e_rows, "esrl_time_per_state": e_total / K,
           "esrl_cpu_per_state": e_cpu / K,
           "ipopt": ip_rows, "load": os.getloadavg(), "horizon": N}
    path = os.environ.get("BENCH_TRAJOPT_JSON")
    if path:
        with open(path, "w") as f:
            json.dump(out, f, indent=1, default=float)


if __name__ == "__main__":
    main()
