"""Why a value-greedy controller crashes the Table 5.6 drone: with gamma = 0.95 at Ts = 0.01 s
(an effective horizon of 1 / (1 - gamma) = 20 steps, 0.2 s) dropping to the ground at once has a
better *discounted* return than flying to the goal, although its undiscounted return is 3x worse.
So even the exact optimal V of the discounted problem ranks "crashed nearby" above "on the way".

    python benchmarks/drone_discount.py              # gamma 0.95 (Table 5.6), 0.99, 0.995

Compares, from a level drone at rest at a horizontal distance dx from the goal [1, 1, 0] and a
height z, over T_sim = 3 s on the exact RK4 step with the crash freeze and reward (5.11):
- fly: the env's guide controller (a cascaded PD that lands the drone on the goal);
- drop: minimum thrust (-m g), no moments: the drone falls and freezes where it lands.
"""
from __future__ import annotations

import argparse

import numpy as np

import esrl

REWARD_5_11 = dict(name="pseudo_huber", on="state", q=[1e3] * 3 + [1.0] * 9, r=[1.0] * 4, cos_dims=[])
CASES = [(0.5, 0.3), (1.0, 0.5), (1.0, 1.0), (2.0, 1.5)]  # (dx [m], z [m])


def rollout(env, x0: np.ndarray, policy, steps: int) -> np.ndarray:
    x, rewards = x0[None].copy(), np.empty(steps)
    for k in range(steps):
        u = policy(x)
        xn = env.step(x, u)
        rewards[k] = env.reward(x, u, xn)[0]
        x = xn
    return rewards


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--gammas", type=float, nargs="+", default=[0.95, 0.99, 0.995])
    ap.add_argument("--t-sim", type=float, default=3.0)
    a = ap.parse_args()
    env = esrl.make("env", "drone", dt=0.01, reward=REWARD_5_11)
    steps = int(round(a.t_sim / env.dt))
    drop = lambda x: np.array([[env.action_low[0], 0.0, 0.0, 0.0]])  # noqa: E731
    print("| dx, z [m] | policy | undiscounted | " + " | ".join(f"gamma {g}" for g in a.gammas) + " |")
    print("|---|---|---|" + "---|" * len(a.gammas))
    for dx, z in CASES:
        x0 = np.zeros(env.n_states)
        x0[:3] = [env.goal[0] - dx, env.goal[1], z]
        for name, policy in (("fly", env.guide_action), ("drop", drop)):
            r = rollout(env, x0, policy, steps)
            disc = [float(np.dot(g ** np.arange(steps), r)) for g in a.gammas]
            print(f"| {dx}, {z} | {name} | {r.sum():,.0f} | " + " | ".join(f"{d:,.0f}" for d in disc) + " |")


if __name__ == "__main__":
    main()
