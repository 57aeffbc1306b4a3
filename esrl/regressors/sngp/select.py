"""Closed-loop model selection among SNGP restarts (beyond the thesis; ``select: closed_loop``).

The thesis keeps the model of best fitness. On Table 4.2 (pendulum, ModeABC, scaled inputs,
docs/session5/sngp_modeabc.md and docs/session6/sngp_modeabc_s6.md) the fitness barely predicts
control success: of 20 independent runs 12 give S >= 96 % and 5 give S <= 51 % with the same
range of fitness (6.5-8.5). What predicts S is the closed loop itself, so a check that
simulates the policy a candidate V gives (the run's own deriver, e.g. Baseline on the discrete
action set) from a *validation* set of initial states and counts the successes picks the model.

Validation states: ``n`` states drawn uniformly from the env's initial-state box with the
generator ``default_rng([seed, VALIDATION_TAG])``. The evaluation states of a run come from
``default_rng(eval.initial_state_seed)`` (a different seed sequence, so the two sets are
independent draws); :func:`make_check` also refuses a validation set that shares a state with
the evaluation states, so the evaluation states and their outcomes never enter the selection.
The dynamics f and the reward are the ones the learner (fuzzy V-iteration) already uses.

A check returns ``{"success": fraction in [0, 1], "mean_return": float}``; candidates are ranked
by success, then mean return (:func:`rank_key`).
"""
from __future__ import annotations

from typing import Any, Callable

import numpy as np

#: second entropy word of the validation-state generator (keeps it apart from any plain seed)
VALIDATION_TAG = 0x5E1EC7


def validation_states(env, n: int, seed: int) -> np.ndarray:
    """``n`` initial states for the check, uniform in the env's initial-state box."""
    return env.sample_initial_states(int(n), np.random.default_rng([int(seed) % (1 << 32), VALIDATION_TAG]))


def make_check(env, deriver, n_steps: int, window: int, band: float, n: int, seed: int,
               eval_states: np.ndarray | None = None, actions: Any = None,
               fallback_model: Any = None) -> Callable[[Any], dict]:
    """A function model -> {"success", "mean_return"} simulating ``deriver`` on ``model`` from
    the validation states (see the module docstring). ``actions``: the action set U given to a
    candidate that has none (the Baseline deriver maximises over ``model.actions``);
    ``fallback_model``: the numeric V given to a candidate that has none, as the pipeline gives
    it to the kept model (chapter 3's fuzzy_baseline and hybrid derivers use it). A deriver that
    ignores the candidate (fuzzy_baseline) scores every restart alike, so the ranking falls to
    the fitness."""
    from esrl.evaluation.metrics import success, trajectory_return
    from esrl.evaluation.simulate import simulate

    x0 = validation_states(env, n, seed)
    if eval_states is not None and len(eval_states):
        ev = np.asarray(eval_states, dtype=np.float64).reshape(-1, x0.shape[1])
        shared = (np.abs(x0[:, None, :] - ev[None, :, :]).max(axis=2) == 0).any()
        if shared:
            raise ValueError("the closed-loop validation states share a state with the evaluation states; "
                             "choose another regressor.select_seed")

    def check(model) -> dict:
        if getattr(model, "actions", None) is None and actions is not None:
            model.actions = actions
        if fallback_model is not None and getattr(model, "fallback_model", None) is None:
            model.fallback_model = fallback_model
        deriver.bind(env, model)
        with np.errstate(all="ignore"):
            sim = simulate(env, deriver, x0, int(n_steps))
        ok = np.asarray(success(env, sim.states, window=window, band=band), dtype=bool).reshape(-1)
        ret = np.array([trajectory_return(r) for r in sim.rewards], dtype=np.float64)
        mean_ret = float(np.mean(ret)) if np.all(np.isfinite(ret)) else -np.inf
        return {"success": float(np.mean(ok)), "mean_return": mean_ret}

    check.states = x0  # for tests and logs
    return check


def rank_key(score: dict) -> tuple[float, float]:
    """Sort key, larger is better: success fraction, then mean return."""
    return (float(score["success"]), float(score["mean_return"]))
