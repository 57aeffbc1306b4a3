"""Data collection by trajectory optimisation (thesis section 5.2) and reference returns (O_t).

``collect`` draws quasi-random initial states (scrambled Sobol or Halton, seeded) in the state
box, optimises a trajectory from each (``esrl.trajopt.horizon.optimize``) and keeps the
successful ones until both the train and the test split have at least their minimum numbers of
trajectories and samples (Tables 5.2, 5.4, 5.6). A failed trajectory is logged and counted,
never stored as a sample; its initial state is replaced by the next point of the sequence.

A sample is one transition (x_k, u*_k, x*_{k+1}, rho_k) of an optimal trajectory, k = 0..N*-1.
``TrajectoryDataset`` stores them as flat arrays with a trajectory index and a split, and saves
them as one ``.npz`` file (plain arrays; no pickles):

    states (S, n), actions (S, m), next_states (S, n), rewards (S,), step (S,) = k,
    trajectory (S,) index into the per-trajectory arrays,
    traj_split (T,) 0 = train / 1 = test, traj_x0 (T, n), traj_horizon (T,) = N*,
    traj_cost (T,) = -sum rho, traj_final (T, n) = x*_{N*},
    failed_x0 (F, n), failed_status (F,) str, gamma (), dt (), meta () JSON string.
"""
from __future__ import annotations

import json
import logging
import time
from dataclasses import dataclass, field

import numpy as np

from esrl.fitters.base import FitData
from esrl.registry import ConfigError
from esrl.trajopt.horizon import TrajOptConfig, Trajectory, batch_size, optimize

log = logging.getLogger(__name__)

SPLITS = ("train", "test")
SUPPORT = ("sobol", "halton", "uniform", "current")


def absorbing_states(env, n: int, how: str, seed: int, skip: int = 0) -> np.ndarray:
    """n quasi-random states moved into the env's absorbing set (``env.to_absorbing``); a
    ConfigError when the env has none."""
    X = env.to_absorbing(quasi_random_states(env, n, how, seed, skip=skip))
    if X is None:
        raise ConfigError(f"absorbing_samples: env={getattr(env, 'plugin_name', type(env).__name__)} has no absorbing "
                          f"states (to_absorbing); use absorbing_samples=0")
    if not np.all(env.frozen(X)):
        raise RuntimeError(f"{type(env).__name__}.to_absorbing returned states that env.frozen does not hold")
    return X


def quasi_random_states(env, n: int, how: str, seed: int, skip: int = 0) -> np.ndarray:
    """n points of a scrambled Sobol / Halton sequence (seeded) scaled to the state box,
    after the first ``skip`` points."""
    lo, hi = np.asarray(env.state_low, dtype=np.float64), np.asarray(env.state_high, dtype=np.float64)
    if how == "uniform":
        rng = np.random.default_rng(seed)
        return rng.uniform(lo, hi, size=(skip + n, env.n_states))[skip:]
    from scipy.stats import qmc  # imported here: scipy.stats costs ~1 s at every esrl start

    if how == "sobol":
        eng = qmc.Sobol(env.n_states, scramble=True, seed=seed)
    elif how == "halton":
        eng = qmc.Halton(env.n_states, scramble=True, seed=seed)
    else:
        raise ConfigError(f"sampler = {how!r} is invalid; valid: sobol, halton, uniform")
    import warnings

    with warnings.catch_warnings():  # batches of any size: the balance warning does not apply
        warnings.simplefilter("ignore", UserWarning)
        if skip:
            eng.fast_forward(skip)
        pts = eng.random(n)
    return qmc.scale(pts, lo, hi)


@dataclass
class TrajectoryDataset:
    states: np.ndarray
    actions: np.ndarray
    next_states: np.ndarray
    rewards: np.ndarray
    step: np.ndarray
    trajectory: np.ndarray
    traj_split: np.ndarray
    traj_x0: np.ndarray
    traj_horizon: np.ndarray
    traj_cost: np.ndarray
    traj_final: np.ndarray
    failed_x0: np.ndarray
    failed_status: np.ndarray
    gamma: float
    dt: float
    meta: dict = field(default_factory=dict)

    # --- construction --------------------------------------------------------------------------
    @classmethod
    def from_trajectories(cls, env, train: list[Trajectory], test: list[Trajectory],
                          failed: list[Trajectory], gamma: float, meta: dict | None = None) -> "TrajectoryDataset":
        n, m = env.n_states, env.n_actions
        trajs = list(train) + list(test)
        split = np.array([0] * len(train) + [1] * len(test), dtype=np.int8)
        S = [], [], [], [], [], []
        for i, t in enumerate(trajs):
            N = t.horizon
            S[0].append(t.states[:-1])
            S[1].append(t.actions)
            S[2].append(t.next_states)
            S[3].append(t.rewards)
            S[4].append(np.arange(N))
            S[5].append(np.full(N, i))
        cat = lambda a, shape: np.concatenate(a) if a else np.zeros(shape)  # noqa: E731
        return cls(
            states=cat(S[0], (0, n)), actions=cat(S[1], (0, m)), next_states=cat(S[2], (0, n)),
            rewards=cat(S[3], (0,)), step=cat(S[4], (0,)).astype(np.int64),
            trajectory=cat(S[5], (0,)).astype(np.int64), traj_split=split,
            traj_x0=np.array([t.x0 for t in trajs]).reshape(-1, n),
            traj_horizon=np.array([t.horizon for t in trajs], dtype=np.int64),
            traj_cost=np.array([t.cost for t in trajs], dtype=np.float64),
            traj_final=np.array([t.states[-1] for t in trajs]).reshape(-1, n),
            failed_x0=np.array([t.x0 for t in failed]).reshape(-1, n),
            failed_status=np.array([t.status for t in failed], dtype=str),
            gamma=float(gamma), dt=float(env.dt), meta=dict(meta or {}))

    def merged(self, other: "TrajectoryDataset") -> "TrajectoryDataset":
        """This data set followed by ``other``'s trajectories (their splits and failures kept);
        both must come from the same env step (dt) and discount."""
        if other.states.shape[1:] != self.states.shape[1:] or other.actions.shape[1:] != self.actions.shape[1:]:
            raise ValueError(f"merged: state / action sizes differ ({self.states.shape[1:]}, "
                             f"{self.actions.shape[1:]} against {other.states.shape[1:]}, {other.actions.shape[1:]})")
        if other.dt != self.dt or other.gamma != self.gamma:
            raise ValueError(f"merged: dt / gamma differ ({self.dt}, {self.gamma} against {other.dt}, {other.gamma})")
        offset = len(self.traj_split)
        kw = {k: np.concatenate([getattr(self, k), getattr(other, k)]) for k in self._ARRAYS}
        kw["trajectory"] = np.concatenate([self.trajectory, other.trajectory + offset])
        return TrajectoryDataset(**kw, gamma=self.gamma, dt=self.dt, meta={**self.meta, "merged": other.meta})

    # --- views ---------------------------------------------------------------------------------
    def _mask(self, split: str) -> np.ndarray:
        if split not in SPLITS:
            raise ValueError(f"split = {split!r} is invalid: train or test")
        return self.traj_split[self.trajectory] == SPLITS.index(split)

    def n_trajectories(self, split: str) -> int:
        return int(np.sum(self.traj_split == SPLITS.index(split)))

    def n_samples(self, split: str) -> int:
        return int(self._mask(split).sum())

    def returns_to_go(self, gamma: float | None = None) -> np.ndarray:
        """(S,) discounted return-to-go sum_j gamma^j r_{k+j} along each sample's trajectory
        (zero after x*_{N*}, which is at the goal): a V^D estimate."""
        g = self.gamma if gamma is None else float(gamma)
        out = np.empty_like(self.rewards)
        for i in np.unique(self.trajectory):
            idx = np.nonzero(self.trajectory == i)[0]
            idx = idx[np.argsort(self.step[idx])]
            acc = 0.0
            for j in idx[::-1]:
                acc = self.rewards[j] + g * acc
                out[j] = acc
        return out

    def test_states(self) -> tuple[np.ndarray, np.ndarray]:
        """(concatenated states x_0..x_{N*} of the test trajectories, their lengths)."""
        chunks, lengths = [], []
        for i in np.nonzero(self.traj_split == 1)[0]:
            idx = np.nonzero(self.trajectory == i)[0]
            idx = idx[np.argsort(self.step[idx])]
            chunks.append(np.vstack([self.states[idx], self.traj_final[i][None]]))
            lengths.append(len(idx) + 1)
        n = self.states.shape[1]
        return (np.concatenate(chunks) if chunks else np.zeros((0, n))), np.asarray(lengths, dtype=np.int64)

    #: the point sets and arrays of ``fit_data``
    FIT_DATA_NAMES = frozenset({"current", "next", "goal", "support", "test", "reward", "target", "test_lengths",
                                "action", "state_low", "state_high", "wrap_mask"})

    def fit_data(self, env, support: str = "sobol", n_support: int = 500, seed: int = 0,
                 absorbing_samples: int = 0) -> FitData:
        """FitData for the fitters (names as esrl.learners.dataset): point sets ``current``,
        ``next``, ``goal``, ``support``, ``test``; arrays ``reward``, ``target`` (return-to-go),
        ``test_lengths``, ``state_low``, ``state_high``, ``wrap_mask``.

        ``absorbing_samples`` K > 0 (beyond the thesis) appends K training samples of the env's
        absorbing states (``env.to_absorbing`` of quasi-random states after the support points):
        x' = x, the goal action, rho(x, u_goal, x) and their exact value rho / (1 - gamma) as the
        target. Optimal trajectories never visit them away from the goal (the crashed drone), so
        without them a fitted V cannot know that a crash is final."""
        if support not in SUPPORT:
            raise ConfigError(f"support = {support!r} is invalid; valid: {', '.join(SUPPORT)}")
        if int(n_support) < 1:
            raise ConfigError(f"n_support = {n_support} is invalid: must be >= 1")
        train = self._mask("train")
        X = self.states[train]
        Xn = self.next_states[train]
        target = self.returns_to_go()[train]
        rewards, actions = self.rewards[train].copy(), self.actions[train].copy()
        sup = X if support == "current" else quasi_random_states(env, int(n_support), support, seed)
        if absorbing_samples:
            from esrl.models.absorbing import absorbing_action

            if not self.gamma < 1.0:
                raise ConfigError(f"absorbing_samples = {absorbing_samples} needs gamma < 1 (their value is "
                                  f"rho / (1 - gamma)); gamma = {self.gamma}")
            Xa = absorbing_states(env, int(absorbing_samples), "sobol" if support == "current" else support, seed,
                                  skip=int(n_support))
            ua = np.broadcast_to(absorbing_action(env), (len(Xa), env.n_actions))
            ra = np.asarray(env.reward(Xa, ua, Xa), dtype=np.float64).reshape(len(Xa))
            X, Xn = np.concatenate([X, Xa]), np.concatenate([Xn, Xa])
            rewards, actions = np.concatenate([rewards, ra]), np.concatenate([actions, ua])
            target = np.concatenate([target, ra / (1.0 - self.gamma)])
        test, lengths = self.test_states()
        points = {"current": X, "next": Xn, "goal": np.asarray(env.goal, dtype=np.float64)[None, :],
                  "support": sup, "test": test}
        arrays = {"reward": rewards, "target": target, "test_lengths": lengths,
                  "action": actions,
                  "state_low": np.asarray(env.state_low, dtype=np.float64),
                  "state_high": np.asarray(env.state_high, dtype=np.float64),
                  "wrap_mask": np.asarray(env.wrap_mask, dtype=bool)}
        return FitData(point_sets=points, arrays=arrays, gamma=self.gamma)

    # --- files ---------------------------------------------------------------------------------
    _ARRAYS = ("states", "actions", "next_states", "rewards", "step", "trajectory", "traj_split", "traj_x0",
               "traj_horizon", "traj_cost", "traj_final", "failed_x0", "failed_status")

    def save(self, path) -> None:
        """One .npz file of plain arrays (written atomically)."""
        import os
        import tempfile

        path = os.fspath(path)
        if not path.endswith(".npz"):
            path += ".npz"
        d = os.path.dirname(os.path.abspath(path))
        fd, tmp = tempfile.mkstemp(dir=d, suffix=".npz")
        os.close(fd)
        try:
            np.savez(tmp, **{k: getattr(self, k) for k in self._ARRAYS}, gamma=np.float64(self.gamma),
                     dt=np.float64(self.dt), meta=np.array(json.dumps(self.meta, default=str)))
            os.replace(tmp, path)
        except BaseException:
            if os.path.exists(tmp):
                os.unlink(tmp)
            raise

    @classmethod
    def load(cls, path) -> "TrajectoryDataset":
        with np.load(path, allow_pickle=False) as z:
            kw = {k: z[k] for k in cls._ARRAYS}
            return cls(**kw, gamma=float(z["gamma"]), dt=float(z["dt"]), meta=json.loads(str(z["meta"])))

    def summary(self) -> dict:
        return {"train_trajectories": self.n_trajectories("train"), "train_samples": self.n_samples("train"),
                "test_trajectories": self.n_trajectories("test"), "test_samples": self.n_samples("test"),
                "failures": int(len(self.failed_status)),
                "mean_horizon": float(self.traj_horizon.mean()) if len(self.traj_horizon) else 0.0}


class CollectInterrupted(KeyboardInterrupt):
    """Ctrl-C during ``collect``: ``dataset`` holds the trajectories of the batches finished
    before it (not a complete data set: its targets were not met)."""

    def __init__(self, dataset: "TrajectoryDataset"):
        super().__init__(f"trajectory sampling interrupted after {len(dataset.traj_horizon)} trajectories")
        self.dataset = dataset


@dataclass
class CollectTargets:
    n_train_samples: int
    n_train_trajectories: int
    n_test_samples: int
    n_test_trajectories: int


def _states_wanted(train, test, targets: CollectTargets, horizon_max: int) -> int:
    """How many more initial states the targets still need (at least 1): the missing
    trajectories, or the missing samples over the mean horizon so far (N_max / 2 before any),
    whichever is more, for train and test together, plus 25 %. Keeps the last batch from
    optimising many states whose trajectories would be thrown away."""
    done = list(train) + list(test)
    mean_h = float(np.mean([t.horizon for t in done])) if done else max(1.0, horizon_max / 2.0)

    def need(ts, n_traj, n_samp):
        miss_s = max(0, n_samp - sum(t.horizon for t in ts))
        return max(0, n_traj - len(ts), int(np.ceil(miss_s / max(mean_h, 1.0))))

    n = need(train, targets.n_train_trajectories, targets.n_train_samples) + \
        need(test, targets.n_test_trajectories, targets.n_test_samples)
    # 25 % more: a few surplus states in a big batch cost far less than one more small batch
    return max(1, int(np.ceil(1.25 * n)))


def collect(env, cfg: TrajOptConfig, targets: CollectTargets, *, sampler: str = "sobol", seed: int = 0,
            gamma: float = 0.95, max_initial_states: int | None = None) -> TrajectoryDataset:
    """Optimise trajectories from quasi-random initial states until the targets are met."""
    t0 = time.perf_counter()
    rng = np.random.default_rng(seed)
    train: list[Trajectory] = []
    test: list[Trajectory] = []
    failed: list[Trajectory] = []
    drawn = 0
    need = targets.n_train_trajectories + targets.n_test_trajectories
    cap = int(max_initial_states or max(20, 5 * need))

    def train_full():
        return (len(train) >= targets.n_train_trajectories and
                sum(t.horizon for t in train) >= targets.n_train_samples)

    def test_full():
        return (len(test) >= targets.n_test_trajectories and
                sum(t.horizon for t in test) >= targets.n_test_samples)

    try:
        while not (train_full() and test_full()):
            if drawn >= cap:
                raise RuntimeError(f"trajopt: drew {drawn} initial states ({len(failed)} failed) without reaching "
                                   f"the targets (train {len(train)} trajectories / {sum(t.horizon for t in train)} "
                                   f"samples, test {len(test)} / {sum(t.horizon for t in test)})")
            k = min(batch_size(env, cfg), cap - drawn, _states_wanted(train, test, targets, cfg.horizon_max))
            x0s = quasi_random_states(env, k, sampler, seed, skip=drawn)
            drawn += k
            for t in optimize(env, x0s, cfg, rng):
                if not t.ok:
                    failed.append(t)
                    continue
                if not train_full():
                    train.append(t)
                elif not test_full():
                    test.append(t)
            log.info("trajopt: %d initial states, train %d traj / %d samples, test %d traj / %d samples, "
                     "%d failed, %.1f s", drawn, len(train), sum(t.horizon for t in train), len(test),
                     sum(t.horizon for t in test), len(failed), time.perf_counter() - t0)
    except KeyboardInterrupt:  # keep the finished batches (a drone data set takes half an hour)
        meta = {"sampler": sampler, "seed": seed, "initial_states_drawn": drawn, "interrupted": True,
                "env": type(env).__name__, "horizon_search": cfg.horizon_search}
        raise CollectInterrupted(TrajectoryDataset.from_trajectories(env, train, test, failed, gamma, meta)) from None
    meta = {"sampler": sampler, "seed": seed, "initial_states_drawn": drawn,
            "runtime_s": time.perf_counter() - t0, "env": type(env).__name__,
            "horizon_search": cfg.horizon_search}
    return TrajectoryDataset.from_trajectories(env, train, test, failed, gamma, meta)


def reference_returns(env, x0s: np.ndarray, n_steps: int, config: TrajOptConfig | None = None,
                      seed: int = 0) -> tuple[np.ndarray, list[str]]:
    """R_t^o of (5.4.2): the return over ``n_steps`` (= T_sim / dt) of the optimal trajectory from
    every initial state (same optimiser and continuation in N as the data, extended to
    n_steps, no horizon search).

    Returns (returns (K,), statuses (K,)); a failed optimisation has return NaN and its status,
    so it can never enter O_t unnoticed."""
    cfg = config or TrajOptConfig(horizon_max=int(n_steps))
    rng = np.random.default_rng(seed)
    x0s = np.atleast_2d(np.asarray(x0s, dtype=np.float64))
    rets = np.full(len(x0s), np.nan)
    statuses: list[str] = []
    for j, t in enumerate(optimize(env, x0s, cfg, rng, horizon=int(n_steps), search=False)):
        statuses.append(t.status)
        if t.ok:
            rets[j] = float(np.sum(t.rewards))
    return rets, statuses
