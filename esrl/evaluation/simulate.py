"""Closed-loop simulation of a deriver on an env, K episodes in lockstep.

Per time step k, for the K_b episodes of a batch at once:

    u_k     = deriver.act(x_k)                 # one batched call, timed
    x_{k+1} = env.step(x_k, u_k)               # x_{k+1} = x_k where env.frozen(x_k)
    r_k     = env.reward(x_k, u_k, x_{k+1})
    v_k     = value_fn(x_k)                    # optional, not timed

so ``states[:, k+1] == env.step(states[:, k], actions[:, k])`` and
``rewards[:, k] == env.reward(states[:, k], actions[:, k], states[:, k+1])`` hold for every
recorded step, frozen or not.

Frozen episodes (a crashed drone): the env keeps a frozen state where it is; the simulator also
enforces x_{k+1} = x_k once ``env.frozen(x_k)`` is true. Their steps are still recorded (T steps
for every episode) and the deriver is still called on the whole batch (derivers may keep per-row
state, so rows are never dropped). The recorded action is the one passed to ``env.step`` and
``env.reward``: the deriver's output (``frozen_action="deriver"``, default) or zeros
(``frozen_action="zero"``).

Runtime: ``deriver.act`` is timed once per step for the whole batch; that time is divided equally
among the episodes of the batch that are not frozen at x_k (among all of them if all are frozen).
Env stepping, rewards, values and logging are not counted: the runtime is the deriver's
(t_alg of T_alg). ``deriver.reset`` is not counted either.

Logging and interruption: with a ``writer`` every step is buffered per episode
(``write_batch_step``) and every episode is written with its summary when its batch completes;
the writer flushes after each episode. A process killed during batch b keeps every episode of the
batches before b (read it after :func:`esrl.io.recover`); ``batch_size`` bounds what a kill can
lose. On a Python exception or KeyboardInterrupt, the steps of the batch in progress are written
too (as incomplete episodes, without summary) before the exception propagates.
"""
from __future__ import annotations

import logging
import time
from dataclasses import dataclass
from typing import Any, Callable

import numpy as np

from esrl.evaluation import metrics
from esrl.progress import Progress

log = logging.getLogger(__name__)
_clock = time.perf_counter  # the timer of deriver.act (a module attribute so tests can fake it)


@dataclass
class SimulationResult:
    """Arrays of K episodes of T steps (see the module docstring for their relation)."""

    states: np.ndarray    # (K, T+1, n): x_0..x_T
    actions: np.ndarray   # (K, T, m): u_0..u_{T-1}
    rewards: np.ndarray   # (K, T): r_k = rho(x_k, u_k, x_{k+1})
    runtimes: np.ndarray  # (K,) seconds of deriver time attributed to each episode
    values: np.ndarray | None  # (K, T+1): V(x_0..x_T), or None without value_fn
    frozen: np.ndarray    # (K, T+1) bool: env.frozen(x_k)
    episodes: np.ndarray  # (K,) episode ids used in the log

    @property
    def returns(self) -> np.ndarray:
        return self.rewards.sum(axis=1)

    def summarize(self, env, **kwargs: Any) -> dict:
        """:func:`esrl.evaluation.metrics.summarize` of these trajectories."""
        return metrics.summarize(env, self.states, self.rewards, runtimes=self.runtimes, **kwargs)


def _make_progress(progress: Any, total: int) -> tuple[Any, bool]:
    if progress is None or progress is False:
        return None, False
    if progress is True:
        return Progress(total=total, desc="simulate", logger=log, unit="step"), True
    if not hasattr(progress, "update"):
        raise TypeError(f"progress must be None, a bool or have update(n); got {type(progress).__name__}")
    return progress, False


def simulate(env, deriver, x0: np.ndarray, n_steps: int, *, writer=None,
             value_fn: Callable[[np.ndarray], np.ndarray] | None = None, progress: Any = None,
             batch_size: int | None = None, episode_offset: int = 0,
             frozen_action: str = "deriver", reset: bool = True,
             success_window: int = metrics.SUCCESS_WINDOW,
             success_band: float = metrics.SUCCESS_BAND) -> SimulationResult:
    """Simulate K = len(x0) episodes of ``n_steps`` steps; see the module docstring.

    ``deriver`` must already be bound (``deriver.bind(env, model)``); ``deriver.reset`` is called
    with the initial states of every batch unless ``reset=False``. ``progress``: None, True (log
    lines / bar through :mod:`esrl.progress`) or an object with ``update(n)`` counting steps.
    Episode ids are ``episode_offset + i``. ``success_window`` / ``success_band``: the success
    test of the logged episode summaries (the run's ``eval.success_steps`` / ``success_band``, so
    that the log agrees with metrics.json)."""
    x0 = np.atleast_2d(np.asarray(x0, dtype=np.float64))
    K, n = x0.shape
    T = int(n_steps)
    m = env.n_actions
    if n != env.n_states:
        raise ValueError(f"x0 has {n} columns but the env has {env.n_states} states")
    if T < 0:
        raise ValueError(f"n_steps = {n_steps} is invalid: must be >= 0")
    if frozen_action not in ("deriver", "zero"):
        raise ValueError(f"frozen_action = {frozen_action!r} is invalid: use 'deriver' or 'zero'")
    bs = K if not batch_size else int(batch_size)
    if bs < 1:
        raise ValueError(f"batch_size = {batch_size} is invalid: must be >= 1")
    if writer is not None:
        writer.describe(dt=env.dt, state_names=env.state_names, action_names=env.action_names)

    states = np.empty((K, T + 1, n))
    actions = np.zeros((K, T, m))
    rewards = np.zeros((K, T))
    runtimes = np.zeros(K)
    values = None if value_fn is None else np.full((K, T + 1), np.nan)
    frozen = np.zeros((K, T + 1), dtype=bool)
    episodes = np.arange(K, dtype=np.int64) + int(episode_offset)
    states[:, 0] = x0
    n_batches = (K + bs - 1) // bs if K else 0
    bar, own_bar = _make_progress(progress, n_batches * T)
    try:
        for b0 in range(0, K, bs):
            sl = slice(b0, min(b0 + bs, K))
            _run_batch(env, deriver, T, sl, states, actions, rewards, runtimes, values, frozen,
                       episodes, writer, value_fn, bar, frozen_action, reset, (success_window, success_band))
    except BaseException:
        if writer is not None:
            try:
                n_partial = writer.write_pending()
                log.warning("simulation interrupted: %d incomplete episodes logged without summary",
                            n_partial)
            except Exception as e:  # never mask the original error
                log.error("could not write the interrupted episodes: %s", e)
        raise
    finally:
        if own_bar:
            bar.close()
    return SimulationResult(states, actions, rewards, runtimes, values, frozen, episodes)


def _run_batch(env, deriver, T, sl, states, actions, rewards, runtimes, values, frozen, episodes,
               writer, value_fn, bar, frozen_action, reset, success_test=None) -> None:
    X = states[sl]  # views into the result arrays
    U, R, F = actions[sl], rewards[sl], frozen[sl]
    Kb = X.shape[0]
    m = U.shape[2]
    ids = episodes[sl].tolist()
    rt = np.zeros(Kb)
    if reset:
        deriver.reset(X[:, 0].copy())
    perf = _clock
    for k in range(T):
        x = X[:, k]
        fr = np.asarray(env.frozen(x), dtype=bool).reshape(Kb)
        F[:, k] = fr
        t0 = perf()
        u = deriver.act(x.copy())
        elapsed = perf() - t0
        u = np.asarray(u, dtype=np.float64)
        if u.shape != (Kb, m):
            if u.size != Kb * m:
                raise ValueError(f"{type(deriver).__name__}.act returned shape {u.shape} for "
                                 f"{Kb} states; expected ({Kb}, {m})")
            u = u.reshape(Kb, m)
        active = ~fr
        n_active = int(active.sum())
        if n_active:
            rt[active] += elapsed / n_active
        else:
            rt += elapsed / Kb
        if fr.any():
            if frozen_action == "zero":
                u = np.where(fr[:, None], 0.0, u)
            xn = np.where(fr[:, None], x, env.step(x, u))
        else:
            xn = env.step(x, u)
        r = np.asarray(env.reward(x, u, xn), dtype=np.float64).reshape(Kb)
        U[:, k] = u
        X[:, k + 1] = xn
        R[:, k] = r
        v = None
        if value_fn is not None:
            v = np.asarray(value_fn(x), dtype=np.float64).reshape(Kb)
            values[sl, k] = v
        if writer is not None:
            writer.write_batch_step(k, x, u, r, v, episodes=ids)
        if bar is not None:
            bar.update(1)
    F[:, T] = np.asarray(env.frozen(X[:, T]), dtype=bool).reshape(Kb)
    if value_fn is not None:
        values[sl, T] = np.asarray(value_fn(X[:, T]), dtype=np.float64).reshape(Kb)
    runtimes[sl] = rt
    if writer is not None:
        finals = X[:, T]
        rets = R.sum(axis=1)
        window, band = success_test or (metrics.SUCCESS_WINDOW, metrics.SUCCESS_BAND)
        succ = metrics.success(env, X, window=window, band=band)
        fdist = metrics.final_distance(env, finals)
        pdist = metrics.position_distance(env, finals)
        for i, j in enumerate(ids):
            writer.write_episode_summary(
                j, final_state=finals[i], steps=T, episode_return=float(rets[i]),
                success=bool(np.atleast_1d(succ)[i]), final_distance=float(np.atleast_1d(fdist)[i]),
                position_distance=float(np.atleast_1d(pdist)[i]), runtime_s=float(rt[i]),
                initial_state=X[i, 0],
                final_value=None if value_fn is None else float(values[sl][i, T]))


__all__ = ["SimulationResult", "simulate"]
