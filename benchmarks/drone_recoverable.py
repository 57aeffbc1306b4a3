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

RECOVERY = dict(glide=0.2, k_att=64.0, eul_rate_max=80.0, pqr_max=80.0, k_rate=200.0, kp_z=24.0, kd_z=32.0,
                kp_xy=9.0, kd_xy=9.0)


def compose(overrides: list[str]):
    from hydra import compose as hydra_compose
    from hydra import initialize_config_module

    from esrl import registry
    from esrl.schema import register_schema

    register_schema()
    registry.load_all_plugins()
    with initialize_config_module(config_module="esrl.conf", version_base="1.3"):
        return hydra_compose("config", overrides=overrides)


def heights(env, x0: np.ndarray, U: np.ndarray, substeps: int = 1, fine=None) -> np.ndarray:
    """(steps, B) heights after each step of the plans U (B, steps, 4) from x0, without the freeze."""
    step_env = fine if fine is not None else env
    x = np.repeat(x0[None], len(U), axis=0)
    zs = []
    for k in range(U.shape[1]):
        for _ in range(substeps):
            x = step_env.integrate(x, U[:, k])
        zs.append(x[:, 2])
    return np.array(zs)


def soft_min(zs: np.ndarray, sharpness: float = 300.0) -> np.ndarray:
    m = zs.min(axis=0)
    return m - np.log(np.exp(-sharpness * (zs - m)).sum(axis=0)) / sharpness


def best_plan(env, x0: np.ndarray, steps: int, starts: int, rng, substeps: int = 1, fine=None) -> np.ndarray:
    lo, hi = np.tile(env.action_low, steps), np.tile(env.action_high, steps)
    n = lo.size

    def f_and_grad(u, h=1e-6):  # central differences, all 2n + 1 plans in one batched rollout
        E = np.eye(n) * h
        s = soft_min(heights(env, x0, np.concatenate([u[None], u + E, u - E]).reshape(-1, steps, 4), substeps, fine))
        return -s[0], -(s[1:n + 1] - s[n + 1:]) / (2 * h)

    guesses = [np.tile(np.r_[env.action_high[0], 0.0, 0.0, 0.0], steps)]
    x, plan = x0[None].copy(), []
    for _ in range(steps):
        u = np.clip(env.guide_action(x, gains=RECOVERY), env.action_low, env.action_high)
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
    return best.x.reshape(steps, 4)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--states", default="8,17,46", help="evaluation state indices, comma-separated")
    ap.add_argument("--steps", type=int, default=40)
    ap.add_argument("--starts", type=int, default=12)
    ap.add_argument("--substeps", type=int, default=1,
                    help="optimise on RK4 with dt / substeps (1 = the benchmark's own step; 10 cannot "
                         "exploit the coarse step's errors at high rates)")
    ap.add_argument("overrides", nargs="*", help="config overrides (default: experiment=table5_7, its 50 states)")
    a = ap.parse_args()
    p = pipeline.prepare(compose(["experiment=table5_7", *a.overrides]))
    env = p.env
    fine = env.__class__(dataclasses.replace(env.config, dt=env.config.dt / 100))
    search = env.__class__(dataclasses.replace(env.config, dt=env.config.dt / a.substeps))
    rng = np.random.default_rng(0)
    for i in (int(s) for s in a.states.split(",")):
        x0 = p.x0[i]
        U = best_plan(env, x0, a.steps, a.starts, rng, a.substeps, search)
        z = heights(env, x0, U[None])[:, 0]
        z_fine = heights(env, x0, U[None], substeps=100, fine=fine)[:, 0]
        x = x0[None].copy()
        rates = [np.abs(x[0, 9:12]).max()]
        for k in range(a.steps):
            x = env.integrate(x, U[k][None])
            rates.append(np.abs(x[0, 9:12]).max())
        print(f"state {i}: z0 {x0[2]:.3f} m; best lowest height over {a.steps * env.config.dt:.2f} s: "
              f"{z.min():+.4f} m (RK4, dt), {z_fine.min():+.4f} m (dt / 100); largest body rate "
              f"{max(rates):.1f} rad/s", flush=True)


if __name__ == "__main__":
    main()
