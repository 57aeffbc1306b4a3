"""Time RSPD (thesis 5.3, Algorithm 7) on the drone. Target: one full evaluation, 50 initial states x
300 steps with all 50 trajectories batched, H = 32, in under 10 minutes on this machine.

V is a hand-written quadratic V(x) = -(x - x_des)^T W (x - x_des), W = diag(1e3 [x, y, z], 1 ...)
(the weights of the reward (5.11)), with its exact gradient, so the figures are the deriver's cost:
the Euler prediction model with its Jacobians over the whole plan, the adjoint pass and the batched
optimiser. Two parts:

1. a sweep of the time per decision against H in {1, 5, 10, 20, 32}: ``--sweep-steps`` closed-loop
   steps of the 50 batched trajectories per H (the first step starts from random plans only; later
   steps also from the shifted cached plan), extrapolated linearly to 300 steps;
2. the full H = 32 evaluation through ``esrl.evaluation.simulate`` (50 x 300 steps), unless
   ``--no-full``.

The machine is shared: wall and process-CPU times are reported with the load average.
``--kernel numpy`` times the numpy rollout (dense step Jacobians), ``auto`` (default) the compiled
one (esrl.derivers.compiled_rollout); the per-decision figure is the median over the sweep's steps
after the first.
Run:  python benchmarks/bench_rspd.py [--sweep-steps 10] [--horizons 1 5 10 20 32] [--no-full]
      [--model euler|rk4] [--kernel auto|numba|numpy]
"""
from __future__ import annotations

import argparse
import os
import time

import numpy as np

import esrl
from esrl.evaluation import simulate
from esrl.models.base import VModel


class QuadV(VModel):
    capabilities = frozenset({"value", "grad", "symbolic"})

    def __init__(self, W, g):
        self.W2 = 2.0 * np.asarray(W, float)  # W symmetric
        self.g = np.asarray(g, float)

    def value(self, x):
        d = np.atleast_2d(x) - self.g
        return -0.5 * np.einsum("bi,ij,bj->b", d, self.W2, d)

    def grad(self, x):
        return -(np.atleast_2d(x) - self.g) @ self.W2

    def value_and_grad(self, x):
        d = np.atleast_2d(x) - self.g
        g = d @ self.W2
        return -0.5 * np.einsum("bi,bi->b", d, g), -g


def make(env, V, H, args):
    d = esrl.make("deriver", "rspd", horizon=H, gamma=args.gamma, model=args.model, iterations=args.iterations,
                  seed=0, kernel=args.kernel)
    d.check_env(env)
    d.bind(env, V)
    return d


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--episodes", type=int, default=50)
    ap.add_argument("--steps", type=int, default=300)
    ap.add_argument("--sweep-steps", type=int, default=10)
    ap.add_argument("--horizons", type=int, nargs="*", default=[1, 5, 10, 20, 32])
    ap.add_argument("--iterations", type=int, default=30)
    ap.add_argument("--model", default="euler")
    ap.add_argument("--gamma", type=float, default=0.99)
    ap.add_argument("--kernel", default="auto")
    ap.add_argument("--no-full", action="store_true")
    args = ap.parse_args()
    env = esrl.make("env", "drone")
    V = QuadV(np.diag([1e3, 1e3, 1e3] + [1.0] * 9), env.goal)
    x0 = env.sample_initial_states(args.episodes, seed=0)
    print(f"numpy {np.__version__}, cores {os.cpu_count()}, drone, {args.episodes} trajectories batched, "
          f"model {args.model}, iterations {args.iterations}, kernel {args.kernel}")
    print(f"load average before: {os.getloadavg()}")
    make(env, V, 2, args).act(x0[:2])  # warm-up: compile the model

    print(f"\n== time per decision against H ({args.sweep_steps} closed-loop steps each, extrapolated to "
          f"{args.steps} steps) ==")
    for H in args.horizons:
        d = make(env, V, H, args)
        d.reset(x0)
        X = x0.copy()
        wall, cpu, calls = [], [], []
        for _ in range(args.sweep_steps):
            t0, c0 = time.perf_counter(), time.process_time()
            U = d.act(X)
            wall.append(time.perf_counter() - t0)
            cpu.append(time.process_time() - c0)
            calls.append(d.last_info["n_calls"])
            X = np.where(env.frozen(X)[:, None], X, env.step(X, U))
        w, c = np.array(wall[1:] or wall), np.array(cpu[1:] or cpu)  # the first step has no cached plan
        print(f"  H = {H:2d}: {1e3 * np.median(w):8.1f} ms per batched step = {1e3 * np.median(w) / args.episodes:7.2f} "
              f"ms per decision (cpu {1e3 * np.median(c) / args.episodes:7.2f}; medians); {np.mean(calls):5.1f} "
              f"optimiser calls per step; {args.steps} steps -> {np.median(w) * args.steps / 60:5.2f} min  "
              f"(load {os.getloadavg()[0]:.2f})")

    if not args.no_full:
        print(f"\n== full evaluation: H = 32, {args.episodes} x {args.steps} steps through simulate() ==")
        d = make(env, V, 32, args)
        t0, c0 = time.perf_counter(), time.process_time()
        res = simulate(env, d, x0, args.steps)
        wall, cpu = time.perf_counter() - t0, time.process_time() - c0
        dist = np.linalg.norm(res.states[:, -1, :3] - env.goal[:3], axis=1)
        print(f"  wall {wall / 60:.2f} min (target < 10 min), cpu {cpu / 60:.2f} min, "
              f"{1e3 * res.runtimes.sum() / (args.episodes * args.steps):.2f} ms per decision (deriver time)")
        print(f"  mean return {res.returns.mean():.1f}, final position distance mean {dist.mean():.3f} m "
              f"(median {np.median(dist):.3f}), episodes that hit the ground: {int(res.frozen[:, -1].sum())}")
    print(f"\nload average after: {os.getloadavg()}")


if __name__ == "__main__":
    main()
