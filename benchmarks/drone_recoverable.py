"""Can the drone avoid the ground from an evaluation state? A numerical check, per state.

    python benchmarks/drone_recoverable.py [--states 8,17,46] [--steps 40] [--starts 12] [overrides ...]

For each state, the actions of the next ``--steps`` steps are chosen to keep the lowest height of
the trajectory as high as possible: direct shooting, L-BFGS-B (scipy) in the action box on a
soft minimum of the heights, from full thrust, the drone guide's ground-recovery gains of
experiment=table5_7_recovery and random plans. The crash freeze is left out, so that the heights
stay smooth. Printed per state:

- the best lowest height in the benchmark's own simulator (the env's RK4 step, dt);
- the same actions integrated 100 times finer (RK4 with dt / 100). A plan can "survive" in the
  benchmark's step only by spinning so fast that one RK4 step of dt is wrong (session 19: state
  17, body rates up to 170 rad/s); the fine integration tells those apart;
- the largest body rate of the plan.

With ``--substeps k`` the search itself integrates with dt / k, so that it cannot exploit the
coarse step (slower by k).

A negative best height means no plan found avoids the ground: numerical evidence (a local
search from many starts), not a proof. The evaluation states are the run's (``eval.*``).
"""
from __future__ import annotations

import argparse
import dataclasses

import numpy as np
from scipy.optimize import minimize

from esrl import pipeline

def compose(overrides: list[str]):
    from hydra import compose as hydra_compose
    from hydra import initialize_config_module

    from esrl import registry
    from esrl.schema import register_schema

    register_schema()
    registry.load_all_plugins()
    with initialize_config_module(config_module="esrl.conf", version_base="1.3"):
        return hydra_compose("config", overrides=overrides)


def rollout(env, x0: np.ndarray, U: np.ndarray, substeps: int = 1) -> np.ndarray:
    """(steps + 1, B, n) states of the plans U (B, steps, m) from x0 on env's RK4 step, each action
    held for ``substeps`` steps of env (an env with dt / substeps), without the crash freeze."""
    x = np.repeat(x0[None], len(U), axis=0)
    xs = [x]
    for k in range(U.shape[1]):
        for _ in range(substeps):
            x = env.integrate(x, U[:, k])
        xs.append(x)
    return np.array(xs)


def soft_min(zs: np.ndarray, sharpness: float = 300.0) -> np.ndarray:
    m = zs.min(axis=0)
    return m - np.log(np.exp(-sharpness * (zs - m)).sum(axis=0)) / sharpness


def best_plan(env, search, substeps: int, x0: np.ndarray, steps: int, starts: int, recovery: dict,
              rng) -> np.ndarray:
    """The plan (steps, m) of highest soft-min height found, judged on ``search`` (env with dt /
    substeps); the starts: full thrust, the ``recovery`` guide in closed loop, random plans."""
    lo, hi = np.tile(env.action_low, steps), np.tile(env.action_high, steps)
    n = lo.size

    def f_and_grad(u, h=1e-6):  # central differences, all 2n + 1 plans in one batched rollout
        E = np.eye(n) * h
        U = np.concatenate([u[None], u + E, u - E]).reshape(-1, steps, env.n_actions)
        s = soft_min(rollout(search, x0, U, substeps)[1:, :, 2])
        return -s[0], -(s[1:n + 1] - s[n + 1:]) / (2 * h)

    guesses = [np.tile(np.r_[env.action_high[0], 0.0, 0.0, 0.0], steps)]
    x, plan = x0[None].copy(), []
    for _ in range(steps):
        u = np.clip(env.guide_action(x, gains=recovery), env.action_low, env.action_high)
        plan.append(u[0])
        x = env.integrate(x, u)
    guesses.append(np.concatenate(plan))
    guesses += [rng.uniform(lo, hi) for _ in range(max(0, starts - 2))]
    best = None
    for u0 in guesses:
        r = minimize(f_and_grad, u0, jac=True, method="L-BFGS-B", bounds=list(zip(lo, hi)),
                     options=dict(maxiter=300))
        if best is None or r.fun < best.fun:
            best = r
    return best.x.reshape(steps, env.n_actions)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--states", default="8,17,46", help="evaluation state indices, comma-separated")
    ap.add_argument("--steps", type=int, default=40)
    ap.add_argument("--starts", type=int, default=12)
    ap.add_argument("--substeps", type=int, default=1,
                    help="optimise on RK4 with dt / substeps (1 = the benchmark's own step; 10 cannot "
                         "exploit the coarse step's errors at high rates)")
    ap.add_argument("overrides", nargs="*",
                    help="config overrides (default: experiment=table5_7_recovery, its 50 states and its "
                         "recovery guide gains, the last guide_gains entry)")
    a = ap.parse_args()
    p = pipeline.prepare(compose(["experiment=table5_7_recovery", *a.overrides]))
    env = p.env
    recovery = dict(p.deriver.config.guide_gains[-1])
    fine = env.__class__(dataclasses.replace(env.config, dt=env.config.dt / 100))
    search = env.__class__(dataclasses.replace(env.config, dt=env.config.dt / a.substeps))
    rng = np.random.default_rng(0)
    for i in (int(s) for s in a.states.split(",")):
        x0 = p.x0[i]
        U = best_plan(env, search, a.substeps, x0, a.steps, a.starts, recovery, rng)[None]
        xs = rollout(env, x0, U)
        z_fine = rollout(fine, x0, U, substeps=100)[1:, 0, 2]
        print(f"state {i}: z0 {x0[2]:.3f} m; best lowest height over {a.steps * env.config.dt:.2f} s: "
              f"{xs[1:, 0, 2].min():+.4f} m (RK4, dt), {z_fine.min():+.4f} m (dt / 100); largest body rate "
              f"{np.abs(xs[:, 0, 9:12]).max():.1f} rad/s", flush=True)


if __name__ == "__main__":
    main()
