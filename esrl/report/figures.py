"""PNG figures of a report, drawn with matplotlib's Agg canvas (no GUI, no pyplot state).

matplotlib is imported inside the functions: ``import esrl`` must stay fast.

- :func:`trajectories_on_contours`: state trajectories over the contours of V and of the Bellman
  RHS max_u [rho(x, u, f(x, u)) + gamma V(f(x, u))] (Figures 2.3 and 5.8), plus a zoom around
  the goal. Envs with more than two state dims: the 2-D slice of the first two dims through the
  goal (the trajectories are projected onto those dims; the figure says so).
- :func:`value_surface`: V as a surface over the same grid.
- :func:`episode_time_series`: states and actions over time of the best, median and worst episode.
- :func:`coverage_map`: the proxy fitter's coverage flags on the training states (Figure 3.3).
- :func:`return_distributions`, :func:`fitness_vs_median_return`: across runs (Figure 4.5).

Figure functions return ``(path, caption)``, or ``(None, reason)`` when the run lacks what the
figure needs (the reason goes to the report's notes; ``None`` reason: nothing to say).
"""
from __future__ import annotations

import logging
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

log = logging.getLogger(__name__)

GRID = 61  # contour grid points per axis
SURFACE_GRID = 41
MAX_RHS_PAIRS = 2_000_000  # (grid state, action) pairs for the RHS contours; beyond: skipped
MAX_EPISODES_DRAWN = 200
PROXY_FITTERS = ("proxy", "gproxy")


@dataclass
class RunData:
    """What the figures of one run use, loaded from its files."""

    run: Any  # esrl.report.build.Run
    env: Any = None
    trajectories: list = field(default_factory=list)
    dt: float | None = None
    state_names: list[str] = field(default_factory=list)
    action_names: list[str] = field(default_factory=list)
    symbolic: Any = None  # SymbolicV from model.json
    value_model: Any = None  # the V the deriver used (or the learned V, for proxy runs)
    value_source: str = ""
    actions: np.ndarray | None = None  # U for the RHS contours
    gamma: float | None = None
    notes: list[str] = field(default_factory=list)


def load_run_data(run) -> RunData:
    """Read the run's trajectories, model files and env (each part optional, with a note)."""
    from esrl import registry
    from esrl.io import mcap_log
    from esrl.report.build import resolved

    d = RunData(run=run)
    job = Path(run.job_dir)
    env_cfg = resolved(run, "env")
    if env_cfg:
        try:
            d.env = registry.make_from_config("env", env_cfg)
        except Exception as e:
            d.notes.append(f"the env cannot be rebuilt from the config ({type(e).__name__}: {e})")
    else:
        d.notes.append("no usable config (.hydra/config.yaml): no env for contours")
    log_path = job / "trajectories.mcap"
    if log_path.exists():
        try:
            d.trajectories = [t for t in mcap_log.read_trajectories(log_path, strict=False) if len(t.rewards)]
            info = mcap_log.read_channel_info(log_path)
            d.dt = info.get("dt")
            d.state_names = list(info.get("state_names") or [])
            d.action_names = list(info.get("action_names") or [])
        except (OSError, ValueError) as e:
            d.notes.append(f"trajectories.mcap unreadable ({e})")
    else:
        d.notes.append("no trajectories.mcap (output.log_trajectories was off)")
    if d.env is not None:
        d.dt = d.dt or d.env.dt
        d.state_names = d.state_names or list(d.env.state_names)
        d.action_names = d.action_names or list(d.env.action_names)
    fitter = run.metrics.get("fitter")
    if (job / "model.json").exists():
        from esrl.models.serialization import load_symbolic_v

        try:
            d.symbolic = load_symbolic_v(job / "model.json")  # validated data, never evaluated
        except (OSError, ValueError) as e:
            d.notes.append(f"model.json refused ({e})")
    if d.symbolic is not None and fitter not in PROXY_FITTERS:
        d.value_model, d.value_source = d.symbolic, "symbolic V (model.json)"
    else:
        # numeric V files: plain arrays, np.load(allow_pickle=False) inside the loaders
        from esrl.models.fuzzy import FuzzyV
        from esrl.regressors.fuzzy_bf import FuzzyBFV

        for name, loader, what in (("fuzzy_bf_v.npz", FuzzyBFV.load, "BF V (fuzzy_bf_v.npz)"),
                                   ("fuzzy_v.npz", FuzzyV.load, "fuzzy V (fuzzy_v.npz)")):
            if (job / name).exists():
                try:
                    d.value_model, d.value_source = loader(job / name), what
                    break
                except (OSError, ValueError, KeyError) as e:
                    d.notes.append(f"{name} refused ({e})")
        if d.value_model is None:
            d.notes.append("no saved V model (model.json, fuzzy_bf_v.npz or fuzzy_v.npz; "
                           "output.save_model was off or the learner has no V): trajectories without contours")
    if d.value_model is not None and d.env is not None:
        n = getattr(d.value_model, "n_states", None) or getattr(d.value_model, "n_vars", None)
        if n is not None and n != d.env.n_states:
            d.notes.append(f"the V model has {n} state variables, the env {d.env.n_states}: no contours")
            d.value_model = None
    d.actions, d.gamma = _action_set(run, d)
    return d


def _action_set(run, d: RunData) -> tuple[np.ndarray | None, float | None]:
    """U and gamma of the RHS contours: the deriver's ``actions`` override, else the model's."""
    from esrl.report.build import resolved

    der = resolved(run, "deriver") or {}
    lrn = resolved(run, "learner") or {}
    gamma = der.get("gamma", lrn.get("gamma"))
    U = None
    if d.env is not None and der.get("actions"):
        from esrl.derivers import bellman

        try:
            U = bellman.override_action_set(der["actions"], d.env, "report")
        except Exception:
            U = None
    if U is None:
        for model in (d.value_model, d.symbolic):
            if model is not None and getattr(model, "actions", None) is not None:
                U = np.atleast_2d(np.asarray(model.actions, dtype=np.float64))
                break
    return U, None if gamma is None else float(gamma)


def model_info(job_dir) -> dict:
    """The ``info`` object of a run's model.json (plain JSON data), {} if none or unreadable."""
    from esrl.io.atomic import read_json

    try:
        info = read_json(Path(job_dir) / "model.json").get("info")
    except (OSError, ValueError, AttributeError):
        return {}
    return info if isinstance(info, dict) else {}


# --- helpers --------------------------------------------------------------------------------------
def _figure(w: float, h: float):
    from matplotlib.figure import Figure

    # a bare Figure renders through the Agg canvas on savefig: no backend or pyplot state involved.
    # No constrained layout: it re-measures every text several times and doubles the draw time.
    return Figure(figsize=(w, h))


def _save(fig, path: Path, **adjust) -> Path:
    fig.subplots_adjust(**{"left": 0.1, "right": 0.95, "bottom": 0.1, "top": 0.9, **adjust})
    fig.savefig(path, dpi=90)
    return path


def _slice(env, n: int = GRID, zoom: float | None = None):
    """Grid over the first two state dims (the others at the goal): (G0, G1, X (n*n, n_states))."""
    lo, hi, goal = (np.asarray(a, dtype=np.float64) for a in (env.state_low, env.state_high, env.goal))
    if zoom is not None:
        half = zoom * (hi - lo) / 2
        lo, hi = np.maximum(lo, goal - half), np.minimum(hi, goal + half)
    g0, g1 = np.linspace(lo[0], hi[0], n), np.linspace(lo[1], hi[1], n)
    G0, G1 = np.meshgrid(g0, g1)
    X = np.tile(goal, (n * n, 1))
    X[:, 0], X[:, 1] = G0.ravel(), G1.ravel()
    return G0, G1, X


def _slice_label(d: RunData) -> str:
    if d.env is None or d.env.n_states <= 2:
        return ""
    names = d.state_names or [f"x{i}" for i in range(d.env.n_states)]
    return (f" - slice of {names[0]}, {names[1]} through the goal (other dims at the goal; "
            f"trajectories projected onto it)")


def _rhs_max(d: RunData, X: np.ndarray) -> np.ndarray | None:
    from esrl.derivers import bellman

    if d.actions is None or d.gamma is None or X.shape[0] * len(d.actions) > MAX_RHS_PAIRS:
        return None
    _, g = bellman.greedy(d.env, d.value_model, X, d.actions, d.gamma)
    return np.where(np.isfinite(g), g, np.nan)


def _path_xy(states: np.ndarray, env) -> tuple[np.ndarray, np.ndarray]:
    """First two state dims of a trajectory, broken (NaN) where a wrapped angle jumps round."""
    x, y = states[:, 0].astype(float), states[:, 1].astype(float)
    if env is not None:
        span = np.asarray(env.state_high, float)[:2] - np.asarray(env.state_low, float)[:2]
        wrap = np.asarray(env.wrap_mask, bool)[:2]
        jump = np.zeros(len(x) - 1, bool)
        for k, v in enumerate((x, y)):
            if wrap[k]:
                jump |= np.abs(np.diff(v)) > span[k] / 2
        if jump.any():
            at = np.nonzero(jump)[0] + 1
            x, y = np.insert(x, at, np.nan), np.insert(y, at, np.nan)
    return x, y


def _costly_split(returns: np.ndarray) -> np.ndarray:
    """Figure 5.8: True for the costliest trajectories whose returns sum to about half the total."""
    order = np.argsort(returns)  # most negative first
    cum = np.cumsum(returns[order])
    costly = np.zeros(len(returns), bool)
    costly[order[: int(np.searchsorted(-cum, -cum[-1] / 2)) + 1]] = True
    return costly


def _draw_paths(ax, d: RunData, trajs, costly) -> None:
    for t, c in zip(trajs, costly):
        x, y = _path_xy(t.states, d.env)
        ax.plot(x, y, color="black" if c else "tab:red", lw=0.9, alpha=0.85)
        ax.plot(t.states[0, 0], t.states[0, 1], "o", ms=3, color="black" if c else "tab:red")
    if d.env is not None:
        ax.plot(d.env.goal[0], d.env.goal[1], "*", ms=12, color="white", mec="black", zorder=5, label="goal")


def _names(d: RunData) -> list[str]:
    n = d.trajectories[0].states.shape[1] if d.trajectories else (d.env.n_states if d.env else 2)
    return d.state_names if len(d.state_names) == n else [f"x{i}" for i in range(n)]


# --- per-run figures ----------------------------------------------------------------------------------
def trajectories_on_contours(d: RunData, path: Path):
    if not d.trajectories:
        return None, "no trajectories logged"
    n = d.trajectories[0].states.shape[1]
    if n < 2:
        return None, "1-D state space (see the time series)"
    trajs = d.trajectories[:MAX_EPISODES_DRAWN]
    returns = np.array([t.episode_return for t in trajs])
    costly = _costly_split(returns)
    panels: list[tuple[str, Any]] = []
    why_not = []
    if d.value_model is not None and d.env is not None:
        panels.append((d.value_source, lambda X: np.asarray(d.value_model.value(X), float).reshape(-1)))
        if d.actions is None or d.gamma is None:
            why_not.append("no action set U or gamma for the Bellman RHS")
        elif GRID * GRID * len(d.actions) > MAX_RHS_PAIRS:
            why_not.append(f"Bellman RHS skipped: {len(d.actions)} actions x {GRID * GRID} grid states is too many")
        else:
            panels.append((f"max over U ({len(d.actions)} actions) of the Bellman RHS",
                           lambda X: _rhs_max(d, X)))
    elif d.env is None:
        why_not.append("no env: trajectories without contours")
    else:
        why_not.append("no saved V model: trajectories without contours")
    cols = max(1, len(panels))
    rows = 2 if panels else 1  # second row: zoom around the goal (as Figure 2.3)
    fig = _figure(5.2 * cols, 4.3 * rows)
    axes = np.atleast_2d(fig.subplots(rows, cols, squeeze=False))
    names = _names(d)
    for c in range(cols):
        for r in range(rows):
            ax = axes[r, c]
            if panels:
                title, fn = panels[c]
                G0, G1, X = _slice(d.env, GRID, zoom=0.2 if r == 1 else None)
                Z = fn(X).reshape(G0.shape)
                if np.isfinite(Z).any():
                    cs = ax.contourf(G0, G1, Z, levels=20, cmap="viridis")
                    ax.contour(G0, G1, Z, levels=10, colors="white", linewidths=0.4, alpha=0.6)
                    fig.colorbar(cs, ax=ax, shrink=0.85)
                ax.set_title(("zoom around the goal: " if r == 1 else "") + title, fontsize=8)
                ax.set_xlim(G0.min(), G0.max())
                ax.set_ylim(G1.min(), G1.max())
            else:
                ax.set_title("state trajectories (no V contours)", fontsize=9)
            _draw_paths(ax, d, trajs, costly)
            ax.set_xlabel(names[0])
            ax.set_ylabel(names[1])
    fig.suptitle(f"{d.run.name}: {len(trajs)} trajectories (o: start, star: goal); black: the costliest "
                 f"ones, summing to half the total return; red: the rest{_slice_label(d)}", fontsize=9)
    _save(fig, path, left=0.08, right=0.98, top=0.9 if rows == 2 else 0.85, bottom=0.08, wspace=0.25, hspace=0.3)
    caption = (f"State trajectories over the contours of the {d.value_source} and the Bellman RHS "
               f"(as Figures 2.3/5.8){_slice_label(d)}." if panels else "State trajectories.")
    if why_not:
        caption += " " + "; ".join(why_not) + "."
    return path, caption


def value_surface(d: RunData, path: Path):
    if d.value_model is None or d.env is None or d.env.n_states < 2:
        return None, None  # the trajectories figure already says why there are no contours
    from mpl_toolkits.mplot3d import Axes3D  # noqa: F401  (registers the 3d projection)

    G0, G1, X = _slice(d.env, SURFACE_GRID)
    Z = np.asarray(d.value_model.value(X), float).reshape(G0.shape)
    fig = _figure(6.5, 5.0)
    ax = fig.add_subplot(projection="3d")
    ax.plot_surface(G0, G1, Z, cmap="viridis", linewidth=0, antialiased=True)
    names = _names(d)
    ax.set_xlabel(names[0])
    ax.set_ylabel(names[1])
    ax.set_zlabel("V", labelpad=12)
    ax.set_title(f"{d.run.name}: {d.value_source}{_slice_label(d)}", fontsize=8)
    _save(fig, path, left=0.02, right=0.95, bottom=0.05, top=0.92)
    return path, f"The {d.value_source} as a surface{_slice_label(d)}."


def episode_time_series(d: RunData, path: Path):
    if not d.trajectories:
        return None, "no trajectories logged"
    returns = np.array([t.episode_return for t in d.trajectories])
    order = np.argsort(returns)
    chosen = {"best": order[-1], "median": order[(len(order) - 1) // 2], "worst": order[0]}
    n = d.trajectories[0].states.shape[1]
    m = d.trajectories[0].actions.shape[1] if d.trajectories[0].actions.ndim == 2 else 0
    s_dims, a_dims = list(range(min(n, 12))), list(range(min(m, 4)))
    dt = d.dt or 1.0
    unit = "s" if d.dt else "step"
    rows = len(s_dims) + len(a_dims)
    fig = _figure(7.5, 1.6 * rows + 0.8)
    axes = fig.subplots(rows, 1, sharex=True, squeeze=False)[:, 0]
    names = _names(d)
    anames = d.action_names if len(d.action_names) == m else [f"u{i}" for i in range(m)]
    colors = {"best": "tab:green", "median": "tab:blue", "worst": "tab:red"}
    for j in dict.fromkeys(chosen.values()):  # one episode may be best and median (few episodes)
        which = [w for w, k in chosen.items() if k == j]
        t = d.trajectories[j]
        lab = f"{'/'.join(which)}: episode {t.episode}, return {returns[j]:.2f}"
        ts = np.arange(t.states.shape[0]) * dt
        for ax, k in zip(axes, s_dims):
            ax.plot(ts, t.states[:, k], color=colors[which[0]], lw=1, label=lab)
            ax.set_ylabel(names[k], fontsize=8)
        ta = np.arange(t.actions.shape[0]) * dt
        for ax, k in zip(axes[len(s_dims):], a_dims):
            ax.step(ta, t.actions[:, k], where="post", color=colors[which[0]], lw=1)
            ax.set_ylabel(anames[k], fontsize=8)
    if d.env is not None:
        for ax, k in zip(axes, s_dims):
            ax.axhline(d.env.goal[k], color="grey", lw=0.6, ls="--")
    axes[0].legend(fontsize=7, loc="best")
    axes[-1].set_xlabel(f"time [{unit}]")
    hidden = (n - len(s_dims)) + (m - len(a_dims))
    fig.suptitle(f"{d.run.name}: states and actions of the best, median and worst episode"
                 + (f" ({hidden} more dims not shown)" if hidden else ""), fontsize=9)
    _save(fig, path, left=0.12, right=0.97, bottom=0.6 / (1.6 * rows + 0.8), top=1 - 0.5 / (1.6 * rows + 0.8),
          hspace=0.15)
    return path, "States and actions over time of the best, median and worst episode (by return)."


def coverage_map(d: RunData, path: Path):
    info = getattr(d.symbolic, "info", None) or {}
    if "coverage" not in info or "coverage_states" not in info:
        return None, None  # only proxy-fitter runs save coverage flags (model.json info)
    C = np.asarray(info["coverage"], dtype=bool).reshape(-1)
    S = np.asarray(info["coverage_states"], dtype=np.float64)
    if S.ndim != 2 or S.shape[0] != C.size or S.shape[1] < 2:
        return None, "model.json coverage flags do not match its coverage states"
    fig = _figure(6.0, 5.0)
    ax = fig.subplots()
    what = "P (proxy-function)"
    if d.env is not None and d.symbolic.n_vars == d.env.n_states:
        G0, G1, X = _slice(d.env, GRID)
        Z = np.asarray(d.symbolic.value(X), float).reshape(G0.shape)
        if np.isfinite(Z).any():
            cs = ax.contourf(G0, G1, Z, levels=30, cmap="Greys", alpha=0.5)
            fig.colorbar(cs, ax=ax, shrink=0.85, label=what)
    ax.scatter(S[C, 0], S[C, 1], s=14, color="tab:green", label=f"fitted correctly ({int(C.sum())})")
    ax.scatter(S[~C, 0], S[~C, 1], s=14, color="tab:red", label=f"not fitted ({int((~C).sum())})")
    names = _names(d)
    ax.set_xlabel(names[0])
    ax.set_ylabel(names[1])
    ax.legend(fontsize=8, loc="upper right")
    proj = " (training states projected onto the first two dims)" if S.shape[1] > 2 else ""
    ax.set_title(f"{d.run.name}: coverage {100 * C.mean():.1f} % of {C.size} samples{proj}", fontsize=9)
    _save(fig, path, left=0.12, right=0.97, bottom=0.1, top=0.92)
    return path, (f"Coverage map of the proxy-function (as Figure 3.3): green where it picks the same "
                  f"action as V, red otherwise{proj}.")


# --- across runs ---------------------------------------------------------------------------------------
def _short(s: str, n: int = 48) -> str:
    return s if len(s) <= n else s[: n - 1] + "…"


def return_distributions(runs, path: Path) -> Path:
    """One horizontal box per run (every trajectory's return a dot); one run: a histogram."""
    if len(runs) == 1:
        r = runs[0]
        fig = _figure(6.5, 4.0)
        ax = fig.subplots()
        ax.hist(r.returns, bins=max(5, min(40, len(r.returns) // 2)), color="tab:blue", edgecolor="white")
        ax.set_xlabel("return")
        ax.set_ylabel("trajectories")
        ax.set_title(f"{r.name}: returns of {len(r.returns)} trajectories", fontsize=9)
        return _save(fig, path)
    fig = _figure(8.0, 1.2 + 0.45 * len(runs))
    ax = fig.subplots()
    data = [np.asarray(r.returns, float) for r in runs]
    ax.boxplot(data, vert=False, widths=0.6, showfliers=False)
    rng = np.random.default_rng(0)  # fixed jitter: the same report twice gives the same figure
    for k, v in enumerate(data, 1):
        ax.plot(v, k + rng.uniform(-0.15, 0.15, len(v)), ".", ms=3, alpha=0.6, color="tab:blue")
    ax.set_yticks(range(1, len(runs) + 1), [_short(f"{r.name} - {r.benchmark}") for r in runs], fontsize=7)
    ax.invert_yaxis()
    ax.set_xlabel("trajectory return")
    ax.set_title("Return distributions per method", fontsize=9)
    h = 1.2 + 0.45 * len(runs)
    return _save(fig, path, left=0.4, right=0.97, bottom=0.6 / h, top=1 - 0.4 / h)


def fitness_vs_median_return(runs, path: Path) -> Path | None:
    """Figure 4.5: every fitted model at (fitness, median return), one colour per method."""
    pts = [(r.label, (r.metrics.get("regression") or {}).get("fitness"), r.metrics["aggregate"].get("median_return"))
           for r in runs]
    pts = [(lab, float(f), float(m)) for lab, f, m in pts
           if isinstance(f, (int, float)) and isinstance(m, (int, float)) and np.isfinite(f) and np.isfinite(m)]
    if len(pts) < 2:
        return None
    fig = _figure(6.5, 4.5)
    ax = fig.subplots()
    for lab in dict.fromkeys(p[0] for p in pts):
        xs = [p[1] for p in pts if p[0] == lab]
        ys = [p[2] for p in pts if p[0] == lab]
        ax.scatter(xs, ys, s=22, label=_short(lab, 30))
    f = np.array([p[1] for p in pts])
    if (f > 0).all() and f.max() / f.min() > 100:
        ax.set_xscale("log")
    ax.set_xlabel("fitness F of the fitted model")
    ax.set_ylabel("median return")
    ax.legend(fontsize=7)
    ax.set_title("Fitted models: fitness against median return", fontsize=9)
    return _save(fig, path)
