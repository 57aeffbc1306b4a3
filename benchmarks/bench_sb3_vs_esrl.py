"""ESRL vs a model-free agent (stable-baselines3 SAC/TD3) on the chapter 5 pendulum (issue 6).

Both sides use one problem and one metric code:

* the env is built from the ESRL overrides with Hydra's compose API and ``esrl.pipeline.prepare``
  (so it is exactly the env of the ESRL run: dt, reward, state/action box), and the 50 evaluation
  initial states are ``prepare(cfg).x0`` (``eval.n_initial_states``/``eval.initial_state_seed``);
* the SB3 agent trains on that env through the Gymnasium adapter ``esrl.gym.EsrlGymEnv``
  (episodes of ``round(t_sim / dt)`` = 150 steps, initial states drawn uniformly from the env's
  init box = the full state box), and is evaluated deterministically by ``esrl.evaluation.
  simulate.simulate`` (the agent wrapped as a deriver) from the same 50 states over the same
  horizon; its metrics come from ``esrl.evaluation.metrics.summarize`` like the pipeline's;
* the ESRL side is ``python -m esrl <overrides> hydra.run.dir=...`` in a subprocess; its
  metrics.json and model.json are read back.

Output: a Markdown table (printed and written to ``--out``, default outputs/bench_sb3.md) and
the same numbers as JSON beside it (``--out`` with suffix .json).

Benchmark-only dependencies (not in esrl's dependencies)::

    pip install torch==2.13.0        # first: the CPU build on disk; plain `torch` pulls CUDA
    pip install stable-baselines3    # then check `pip show torch` still says 2.13.0

Usage::

    python benchmarks/bench_sb3_vs_esrl.py                       # SAC [64, 64], 20k steps, seed 0
    python benchmarks/bench_sb3_vs_esrl.py --seeds 3 --steps 50000 --algo td3
    python benchmarks/bench_sb3_vs_esrl.py --esrl-run-dir outputs/some_run   # reuse an ESRL run
    python benchmarks/bench_sb3_vs_esrl.py --esrl-overrides "bench=table5_2/pendulum combo=ch5/esrl"
"""
from __future__ import annotations

import argparse
import json
import os
import shlex
import statistics
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

CH5_BENCH = ROOT / "conf" / "bench" / "table5_2" / "pendulum.yaml"
CH5_COMBO = ROOT / "conf" / "combo" / "ch5" / "esrl.yaml"
BENCH_OVERRIDES = "bench=table5_2/pendulum combo=ch5/esrl"
# Chapter 5 pendulum (Table 5.2) spelled out, for a tree without the ch5 bench/combo configs:
# dt 0.02, T_sim 3 s (150 steps), gamma 0.95 (learner and RSPD), reward (5.9), RSPD with the
# horizon H of the horizon-weighted fitness, 50 evaluation initial states.
FALLBACK_OVERRIDES = ("env=pendulum env/reward=pendulum_ch5 env.dt=0.02 learner=trajopt learner.gamma=0.95 "
                      "regressor=sngp fitter=horizon deriver=rspd deriver.gamma=0.95 "
                      "deriver.horizon_from_model=true eval.t_sim=3.0 eval.n_initial_states=50")


def default_esrl_overrides() -> str:
    return BENCH_OVERRIDES if CH5_BENCH.exists() and CH5_COMBO.exists() else FALLBACK_OVERRIDES


# --- the problem, composed exactly as the pipeline composes it --------------------------------
def compose(overrides: list[str]):
    from hydra import compose as hydra_compose, initialize_config_module
    from hydra.core.global_hydra import GlobalHydra

    import esrl
    from esrl.schema import register_schema

    register_schema()
    esrl.registry.load_all_plugins()
    GlobalHydra.instance().clear()
    with initialize_config_module(config_module="esrl.conf", version_base="1.3"):
        return hydra_compose("config", overrides=[o for o in overrides if not o.startswith("hydra.")])


def prepare_problem(overrides: list[str], seed: int):
    from esrl.pipeline import prepare

    cfg = compose(overrides + [f"seed={seed}"])
    return prepare(cfg)


# --- the SB3 agent -----------------------------------------------------------------------------
def obs_transform(kind: str, env):
    """states (B, n) -> observations (B, d) of the agent: raw, or the pendulum's (cos, sin, w/w_max)."""
    wrap = list(env.wrap_dims)
    other = [i for i in range(env.n_states) if i not in wrap]
    span = np.maximum(np.abs(env.state_low[other]), np.abs(env.state_high[other]))
    span = np.where(np.isfinite(span) & (span > 0), span, 1.0)
    if kind == "raw":
        return lambda x: np.asarray(x, dtype=np.float32), env.n_states
    if kind != "trig":
        raise ValueError(f"--obs {kind!r}: use trig or raw")

    def f(x):
        x = np.atleast_2d(np.asarray(x, dtype=np.float64))
        return np.concatenate([np.cos(x[:, wrap]), np.sin(x[:, wrap]), x[:, other] / span],
                              axis=1).astype(np.float32)
    return f, 2 * len(wrap) + len(other)


def make_train_env(p, obs_kind: str, reward_scale: float):
    import gymnasium
    from gymnasium import spaces

    from esrl.gym import EsrlGymEnv

    base = EsrlGymEnv(p.env, max_episode_steps=p.n_steps)
    f, d = obs_transform(obs_kind, p.env)

    class Obs(gymnasium.ObservationWrapper):
        def __init__(self, env):
            super().__init__(env)
            self.observation_space = spaces.Box(-np.inf, np.inf, shape=(d,), dtype=np.float32)

        def observation(self, x):
            return f(x)[0]

    class Scale(gymnasium.RewardWrapper):  # training signal only; evaluation uses esrl's rewards
        def reward(self, r):
            return r * reward_scale

    return Scale(Obs(base)), base, f


class SB3Deriver:
    """A trained SB3 policy as an esrl deriver (``reset``/``act`` on state batches)."""

    def __init__(self, model, obs_fn):
        self.model, self.obs_fn = model, obs_fn

    def reset(self, x0):
        pass

    def act(self, x):
        u, _ = self.model.predict(self.obs_fn(x), deterministic=True)
        return np.asarray(u, dtype=np.float64).reshape(len(x), -1)


def n_params(module) -> int:
    return int(sum(p.numel() for p in module.parameters()))


def run_sb3(p, args, seed: int) -> dict:
    import torch
    from stable_baselines3 import SAC, TD3
    from stable_baselines3.common.noise import NormalActionNoise

    from esrl.evaluation.metrics import summarize
    from esrl.evaluation.simulate import simulate

    torch.set_num_threads(args.threads)
    env = p.env
    box_ok = bool(np.allclose(env.init_low, env.state_low) and np.allclose(env.init_high, env.state_high))
    train_env, base, obs_fn = make_train_env(p, args.obs, args.reward_scale)
    train_env.reset(seed=seed)
    train_env.action_space.seed(seed)
    kw = dict(learning_rate=args.lr, gamma=args.gamma, batch_size=256, buffer_size=max(args.steps, 1000),
              learning_starts=min(1000, args.steps // 10), policy_kwargs=dict(net_arch=list(args.net)),
              seed=seed, verbose=0, device="cpu")
    if args.algo == "sac":
        model = SAC("MlpPolicy", train_env, **kw)
        actor_inference = [model.actor.latent_pi, model.actor.mu]  # log_std is unused when deterministic
        critics = [model.critic]
        target = [model.critic_target]
    else:
        m = env.n_actions
        span = float(np.mean(env.action_high - env.action_low) / 2)
        model = TD3("MlpPolicy", train_env,
                    action_noise=NormalActionNoise(np.zeros(m), 0.1 * span * np.ones(m)), **kw)
        actor_inference = [model.actor]
        critics = [model.critic]
        target = [model.actor_target, model.critic_target]
    t0, c0 = time.perf_counter(), time.process_time()
    model.learn(total_timesteps=args.steps, progress_bar=False)
    train_s = time.perf_counter() - t0
    train_cpu_s = time.process_time() - c0
    env_steps = int(model.num_timesteps)

    deriver = SB3Deriver(model, obs_fn)
    t0 = time.perf_counter()
    sim = simulate(env, deriver, p.x0, p.n_steps, batch_size=p.eval.batch_size)
    sim_s = time.perf_counter() - t0
    metrics = summarize(env, sim.states, sim.rewards, runtimes=sim.runtimes,
                        window=p.eval.success_steps, band=p.eval.success_band)

    # the adapter gives the same episode as simulate (reset(options=...) from an evaluation state)
    x, _ = base.reset(options={"initial_state": p.x0[0]})
    ret = 0.0
    for _ in range(p.n_steps):
        x, r, term, trunc, _ = base.step(deriver.act(x[None])[0])
        ret += r
        if term or trunc:
            break
    adapter_check = abs(ret - metrics["per_trajectory"]["return"][0]) <= 1e-6 * max(1.0, abs(ret))

    actor_p = sum(n_params(mod) for mod in actor_inference)
    return {
        "seed": seed, "algo": args.algo.upper(), "train_s": train_s, "train_cpu_s": train_cpu_s,
        "simulate_s": sim_s,
        "env_steps": env_steps, "actor_params": actor_p,
        "actor_module_params": n_params(model.actor),
        "total_params": n_params(model.actor) + sum(n_params(c) for c in critics),
        "total_params_with_targets": n_params(model.actor) + sum(n_params(c) for c in critics + target),
        "init_box_is_state_box": box_ok, "adapter_check": bool(adapter_check),
        "aggregate": metrics["aggregate"], "returns": metrics["per_trajectory"]["return"],
    }


# --- the ESRL side ------------------------------------------------------------------------------
def tree_size(nodes, k, memo):
    if k in memo:
        return memo[k]
    op, arg = nodes[k]
    s = 1 if op in ("var", "const") else 1 + sum(tree_size(nodes, c, memo) for c in arg)
    memo[k] = s
    return s


def model_size(path: Path) -> dict:
    from esrl.models.symbolic import SymbolicV
    from esrl.regressors.sngp.graph import complexity as tree_complexity

    v = SymbolicV.load(path)
    g = v.graph
    coef = [float(c) for c in np.asarray(v.coef).reshape(-1)]
    reach = g.reachable
    consts = sum(1 for k in reach if g.nodes[k][0] == "const")
    memo: dict = {}
    sizes = [tree_size(g.nodes, o, memo) for o in g.outputs]
    nz = sum(1 for b in coef[1:] if b != 0.0)
    return {
        "features": len(g.outputs), "nonzero_features": nz,
        "graph_nodes": len(reach),  # shared sub-expressions once
        "tree_nodes": int(tree_complexity(sizes, coef)),  # beta_0 + sum beta_j p_j as a tree
        "coefficients": len(coef), "constants": consts,
        "numbers": sum(1 for b in coef if b != 0.0) + consts,  # all fitted/stored numbers
    }


def run_esrl(overrides: list[str], run_dir: Path, seed: int, reuse: bool) -> dict:
    run_dir = Path(run_dir).resolve()
    metrics_path = run_dir / "metrics.json"
    wall_path = run_dir / "bench_wall.json"
    if not (reuse and metrics_path.exists()):
        import resource

        cmd = [sys.executable, "-m", "esrl", *overrides, f"seed={seed}", f"hydra.run.dir={run_dir}"]
        print("+", " ".join(shlex.quote(c) for c in cmd), flush=True)
        ru0 = resource.getrusage(resource.RUSAGE_CHILDREN)
        t0 = time.perf_counter()
        proc = subprocess.run(cmd, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        wall = time.perf_counter() - t0
        ru1 = resource.getrusage(resource.RUSAGE_CHILDREN)
        cpu = (ru1.ru_utime - ru0.ru_utime) + (ru1.ru_stime - ru0.ru_stime)
        run_dir.mkdir(parents=True, exist_ok=True)
        (run_dir / "bench_stdout.log").write_text(proc.stdout)
        if proc.returncode != 0:
            sys.stderr.write(proc.stdout[-4000:])
            raise SystemExit(f"the ESRL run failed (exit {proc.returncode}); log: {run_dir / 'bench_stdout.log'}")
        wall_path.write_text(json.dumps({"wall_s": wall, "cpu_s": cpu, "load": os.getloadavg()[0]}))
    m = json.loads(metrics_path.read_text())
    t = m.get("timings", {})
    stages = sum(float(v) for v in t.values())
    w = json.loads(wall_path.read_text()) if wall_path.exists() else {}
    out = {"seed": seed, "run_dir": str(run_dir), "wall_s": w.get("wall_s", stages), "cpu_s": w.get("cpu_s"),
           "wall_measured": "wall_s" in w, "timings": t, "stages_s": stages,
           "aggregate": m["aggregate"] if "aggregate" in m else {k: m.get(k) for k in ("mean_return",)},
           "returns": m.get("per_trajectory", {}).get("return"),
           "horizon": (m.get("regression") or {}).get("horizon"),
           "learner_info": m.get("learner_info", {})}
    model = run_dir / "model.json"
    out["model"] = model_size(model) if model.exists() else None
    return out


# --- report -----------------------------------------------------------------------------------
def _mean(xs):
    xs = [x for x in xs if x is not None]
    return statistics.fmean(xs) if xs else None


def _fmt(x, nd=1):
    if x is None:
        return "-"
    if isinstance(x, bool):
        return str(x)
    if isinstance(x, int):
        return f"{x:,}"
    return f"{x:,.{nd}f}"


def _cell(vals, nd=1):
    vals = [v for v in vals if v is not None]
    if not vals:
        return "-"
    if len(vals) == 1:
        return _fmt(vals[0], nd)
    return f"{_fmt(statistics.fmean(vals), nd)} (" + ", ".join(_fmt(v, nd) for v in vals) + ")"


def table(esrl_runs: list[dict], sb3_runs: list[dict], info: dict) -> str:
    A = lambda runs, k: [r["aggregate"].get(k) for r in runs]  # noqa: E731
    algo = sb3_runs[0]["algo"] if sb3_runs else "SB3"
    rows = [
        ("success rate [%]", _cell(A(esrl_runs, "success_percent")), _cell(A(sb3_runs, "success_percent"))),
        ("mean return", _cell(A(esrl_runs, "mean_return")), _cell(A(sb3_runs, "mean_return"))),
        ("median return", _cell(A(esrl_runs, "median_return")), _cell(A(sb3_runs, "median_return"))),
        ("mean final distance D (scaled)", _cell(A(esrl_runs, "mean_final_distance"), 3),
         _cell(A(sb3_runs, "mean_final_distance"), 3)),
        ("training wall time [s]",
         _cell([r["wall_s"] for r in esrl_runs]) + " (subprocess total)", _cell([r["train_s"] for r in sb3_runs])),
        ("CPU time [s] (load-independent)", _cell([r.get("cpu_s") for r in esrl_runs]) + " (subprocess)",
         _cell([r["train_cpu_s"] for r in sb3_runs]) + " (training)"),
        ("  split [s]", "; ".join(f"{k[:-2]} {_cell([r['timings'].get(k) for r in esrl_runs])}"
                                  for k in ("learn_s", "regress_s", "simulate_s")),
         f"train {_cell([r['train_s'] for r in sb3_runs])}; simulate {_cell([r['simulate_s'] for r in sb3_runs], 2)}"),
        ("environment steps", _esrl_steps(esrl_runs), _cell([r["env_steps"] for r in sb3_runs], 0)),
        ("policy size", _esrl_size(esrl_runs), _sb3_size(sb3_runs)),
    ]
    head = f"| | ESRL | {algo} (stable-baselines3) |\n|---|---|---|\n"
    body = "\n".join(f"| {a} | {b} | {c} |" for a, b, c in rows)
    notes = "\n".join(f"- {k}: {v}" for k, v in info.items())
    return head + body + "\n\n" + notes + "\n"


def _esrl_steps(runs):
    li = [r["learner_info"] for r in runs]
    if not li or not any("train_samples" in x for x in li):
        return "-"
    n = [int(x.get("train_samples", 0)) + int(x.get("test_samples", 0)) for x in li]
    return (f"0 on the system (model-based); {_cell(n, 0)} transitions in its optimal trajectories "
            f"(train + test)")


def _esrl_size(runs):
    ms = [r["model"] for r in runs if r.get("model")]
    if not ms:
        return "-"
    f = lambda k: _cell([m[k] for m in ms], 0)  # noqa: E731
    return (f"V: {f('features')} features, {f('graph_nodes')} graph nodes ({f('tree_nodes')} as a tree), "
            f"{f('coefficients')} coefficients + {f('constants')} constants")


def _sb3_size(runs):
    if not runs:
        return "-"
    f = lambda k: _cell([r[k] for r in runs], 0)  # noqa: E731
    return (f"actor (inference) {f('actor_params')} parameters; "
            f"actor + critics {f('total_params')} ({f('total_params_with_targets')} with target nets)")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--esrl-overrides", default=None,
                    help=f"ESRL Hydra overrides (default: {BENCH_OVERRIDES!r} if those configs exist, "
                         f"else {FALLBACK_OVERRIDES!r})")
    ap.add_argument("--esrl-run-dir", default=None,
                    help="run dir of the ESRL run (one seed: this dir; several: dir/seed<k>); an existing "
                         "metrics.json there is reused (with the wall time it recorded, else the sum of its stage "
                         "timings)")
    ap.add_argument("--esrl-time-budget", type=float, default=180.0,
                    help="append regressor.time_budget_s=<this> to the ESRL overrides (unless they set it): "
                         "SNGP's Table 5.2 G_max = 1500 generations x 10 threads takes hours on 2 shared "
                         "cores; 0 = no cap (the thesis setting)")
    ap.add_argument("--esrl-optimality", action="store_true",
                    help="keep the bench's eval.optimality (reference trajectory optimisation from every "
                         "evaluation state, an evaluation cost counted in the subprocess wall time); "
                         "default: append eval.optimality=false")
    ap.add_argument("--no-esrl", action="store_true", help="SB3 side only")
    ap.add_argument("--algo", choices=("sac", "td3"), default="sac")
    ap.add_argument("--steps", type=int, default=20_000, help="SB3 environment steps per seed")
    ap.add_argument("--seeds", type=int, default=1, help="number of seeds (0..N-1), both sides")
    ap.add_argument("--gamma", type=float, default=0.98,
                    help="SB3 discount (the thesis' 0.95 is the ESRL value-function discount)")
    ap.add_argument("--lr", type=float, default=1e-3)
    ap.add_argument("--net", type=int, nargs="+", default=[64, 64], help="hidden layers of actor and critics")
    ap.add_argument("--obs", choices=("trig", "raw"), default="trig",
                    help="agent input: (cos a, sin a, w / w_max) or the raw esrl state")
    ap.add_argument("--reward-scale", type=float, default=0.01, help="training reward multiplier for SB3")
    ap.add_argument("--threads", type=int, default=1, help="torch threads (the machine has 2 cores)")
    ap.add_argument("--out", default=str(ROOT / "outputs" / "bench_sb3.md"))
    args = ap.parse_args(argv)

    ov_str = args.esrl_overrides if args.esrl_overrides is not None else default_esrl_overrides()
    overrides = shlex.split(ov_str)
    if args.esrl_time_budget > 0 and not any(o.startswith("regressor.time_budget_s=") for o in overrides):
        overrides.append(f"regressor.time_budget_s={args.esrl_time_budget:g}")
    if not args.esrl_optimality and not any(o.startswith("eval.optimality=") for o in overrides):
        overrides.append("eval.optimality=false")
    seeds = list(range(args.seeds))
    load0 = os.getloadavg()
    t_all = time.perf_counter()

    esrl_runs, sb3_runs = [], []
    if not args.no_esrl:
        base_dir = Path(args.esrl_run_dir) if args.esrl_run_dir else ROOT / "outputs" / "bench_sb3" / time.strftime(
            "esrl_%Y%m%d_%H%M%S")
        for s in seeds:
            d = base_dir if len(seeds) == 1 else base_dir / f"seed{s}"
            r = run_esrl(overrides, d, s, reuse=args.esrl_run_dir is not None)
            esrl_runs.append(r)
            a = r["aggregate"]
            print(f"ESRL seed {s}: success {a.get('success_percent')} %, median return {a.get('median_return'):.1f}, "
                  f"wall {r['wall_s']:.1f} s, load {os.getloadavg()[0]:.2f}", flush=True)
    p = None
    for s in seeds:
        p = prepare_problem(overrides, s)
        r = run_sb3(p, args, s)
        sb3_runs.append(r)
        a = r["aggregate"]
        print(f"{r['algo']} seed {s}: success {a['success_percent']} %, median return {a['median_return']:.1f}, "
              f"train {r['train_s']:.1f} s, {r['env_steps']} steps, load {os.getloadavg()[0]:.2f}", flush=True)
    if p is not None and esrl_runs and esrl_runs[0]["returns"] is not None:
        # the same 50 initial states on both sides (the ESRL run's per-trajectory count matches)
        assert len(esrl_runs[0]["returns"]) == len(p.x0)

    import platform

    try:
        import stable_baselines3
        import torch
        versions = f"stable-baselines3 {stable_baselines3.__version__}, torch {torch.__version__}"
    except ImportError:
        versions = "-"
    info = {
        "ESRL overrides": f"`{' '.join(overrides)}`",
        "problem": (f"{p.env.plugin_name}, dt {p.env.dt}, {p.n_steps} steps ({p.eval.t_sim} s), "
                    f"{len(p.x0)} initial states (seed {p.eval.initial_state_seed}), actions in "
                    f"[{p.env.action_low[0]}, {p.env.action_high[0]}]") if p else "-",
        "SB3": (f"{args.algo.upper()} MlpPolicy {args.net}, lr {args.lr}, gamma {args.gamma}, obs {args.obs}, "
                f"training reward x {args.reward_scale}, {args.steps} steps, episodes of {p.n_steps if p else '?'} "
                f"steps from uniform initial states on the full state box "
                f"({all(r['init_box_is_state_box'] for r in sb3_runs)}), torch threads {args.threads}; "
                f"evaluation deterministic via esrl simulate + summarize; adapter cross-check "
                f"{all(r['adapter_check'] for r in sb3_runs)}"),
        "seeds": seeds,
        "machine": f"{platform.processor() or platform.machine()}, {os.cpu_count()} cores; {versions}",
        "load average (start / end)": f"{load0[0]:.2f} / {os.getloadavg()[0]:.2f}",
        "benchmark wall time [s]": f"{time.perf_counter() - t_all:.1f}",
    }
    md = table(esrl_runs, sb3_runs, info)
    print("\n" + md)
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text("# ESRL vs stable-baselines3, chapter 5 pendulum\n\n" + md)
    out.with_suffix(".json").write_text(json.dumps(
        {"esrl": esrl_runs, "sb3": sb3_runs, "info": info, "args": vars(args)}, indent=1, default=str))
    print(f"wrote {out} and {out.with_suffix('.json')}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
