"""Replay: episodes in flat arrays, horizon slices that never cross an episode, n-step returns.

Episodes are appended whole, so every derived index (valid slice starts, n-step targets) is computed
once per episode, not per sample: sampling is a few vectorised gathers.

Several tasks' data stay in one buffer per task (`ReplayBuffer(task=i)`), sampled together by `TaskMixture`: each
task its share of every batch, each sample with its own task's best return (return weighting never compares tasks).
The mixture pools its buffers' arrays once, so a batch of 50 tasks' slices is one gather, as a single task's is.
"""

from __future__ import annotations

from dataclasses import dataclass, fields

import numpy as np

from dcwm_pipeline.data.episode import Episode
from dcwm_pipeline.errors import DcwmError


@dataclass
class Batch:
    """A batch of B slices: obs [B, H+1, obs_dim], actions/rewards [B, H, …], and n-step critic targets."""

    obs: np.ndarray
    actions: np.ndarray
    rewards: np.ndarray
    nstep_return: np.ndarray  # [B] Σ_{k<m} γ^k r_{t+k}, m = min(n, steps left in the episode)
    nstep_discount: np.ndarray  # [B] γ^m, or 0 when the episode terminated within those m steps
    nstep_obs: np.ndarray  # [B, obs_dim] observation at t+m to bootstrap from
    episode_return: np.ndarray  # [B] the undiscounted return of the whole episode each slice comes from
    best_return: np.ndarray  # [B] the highest episode return of the data each slice was drawn with (its buffer's)
    task: np.ndarray | None = None  # [B] int64 each slice's task index (a multi-task agent's); None: one task


def concat_batches(parts: list[Batch]) -> Batch:
    """One batch of the rows of `parts`, in order (each row keeps its best return and task)."""
    if len(parts) == 1:
        return parts[0]
    values = {}
    for f in fields(Batch):
        arrays = [getattr(p, f.name) for p in parts]
        if all(a is None for a in arrays):
            values[f.name] = None
        elif any(a is None for a in arrays):
            raise ValueError(f"cannot mix batches with and without {f.name}")
        else:
            values[f.name] = np.concatenate(arrays)
    return Batch(**values)


@dataclass
class _Pooled:
    """One or more buffers' episodes in flat arrays, with every valid slice start and, per slice, the best return
    and task of the buffer it came from: a batch of any mix of them is one gather (`gather`), however many tasks."""

    obs: np.ndarray
    act: np.ndarray
    rew: np.ndarray
    ret: np.ndarray
    disc: np.ndarray
    next_row: np.ndarray  # absolute obs row of each step's bootstrap observation
    starts: np.ndarray  # [S, 2] (obs row, step row) of every valid slice start
    slice_return: np.ndarray  # [S] its episode's return
    slice_best: np.ndarray  # [S] its buffer's best episode return
    slice_task: np.ndarray | None  # [S] its buffer's task; None: the buffers name none

    @property
    def num_slices(self) -> int:
        return len(self.starts)

    @classmethod
    def of(cls, buffers: list[ReplayBuffer]) -> _Pooled:
        obs_off = np.cumsum([0] + [b._obs_rows for b in buffers])
        step_off = np.cumsum([0] + [b._step_rows for b in buffers])

        def cat(parts: list[np.ndarray], empty: np.ndarray) -> np.ndarray:
            return np.concatenate(parts) if parts else empty

        starts = [s + (obs_off[i], step_off[i]) for i, b in enumerate(buffers) for s in b._starts]
        per_buffer = [sum(len(s) for s in b._starts) for b in buffers]
        tasks = (
            None
            if any(b.task is None for b in buffers)
            else np.repeat([b.task for b in buffers], per_buffer).astype(np.int64)
        )
        return cls(
            cat([o for b in buffers for o in b._obs], np.zeros((0, buffers[0].obs_dim), np.float32)),
            cat([a for b in buffers for a in b._act], np.zeros((0, buffers[0].act_dim), np.float32)),
            cat([r for b in buffers for r in b._rew], np.zeros(0, np.float32)),
            cat([r for b in buffers for r in b._ret], np.zeros(0, np.float32)),
            cat([d for b in buffers for d in b._disc], np.zeros(0, np.float32)),
            cat([n + obs_off[i] for i, b in enumerate(buffers) for n in b._next], np.zeros(0, np.int64)),
            cat(starts, np.zeros((0, 2), np.int64)),
            cat([r for b in buffers for r in b._slice_return], np.zeros(0, np.float32)),
            np.repeat(np.array([b.best_return for b in buffers], np.float32), per_buffer),
            tasks,
        )

    def gather(self, rows: np.ndarray, horizon: int) -> Batch:
        """The batch of slices `rows` (indices into `starts`)."""
        pick = self.starts[rows]
        o, s = pick[:, 0], pick[:, 1]
        obs = self.obs[o[:, None] + np.arange(horizon + 1)]
        actions = self.act[s[:, None] + np.arange(horizon)]
        rewards = self.rew[s[:, None] + np.arange(horizon)]
        return Batch(
            obs,
            actions,
            rewards,
            self.ret[s],
            self.disc[s],
            self.obs[self.next_row[s]],
            self.slice_return[rows],
            self.slice_best[rows],
            None if self.slice_task is None else self.slice_task[rows],
        )


class ReplayBuffer:
    def __init__(
        self, obs_dim: int, act_dim: int, horizon: int, n_step: int, gamma: float, task: int | None = None
    ) -> None:
        self.obs_dim, self.act_dim = obs_dim, act_dim
        self.task = task  # the task index its batches name (Batch.task); None: no task
        self.horizon, self.n_step, self.gamma = horizon, n_step, gamma
        self._obs: list[np.ndarray] = []
        self._act: list[np.ndarray] = []
        self._rew: list[np.ndarray] = []
        self._term: list[np.ndarray] = []
        self._ret: list[np.ndarray] = []
        self._disc: list[np.ndarray] = []
        self._next: list[np.ndarray] = []  # absolute obs row of the bootstrap observation
        self._starts: list[np.ndarray] = []  # (obs_row, step_row) of every valid slice start
        self._slice_return: list[np.ndarray] = []  # per valid slice start, its episode's return
        self.best_return = float("-inf")
        self._obs_rows = 0
        self._step_rows = 0
        self._dirty = True
        self.episodes = 0

    def __len__(self) -> int:
        """Number of transitions."""
        return self._step_rows

    @property
    def num_slices(self) -> int:
        return int(sum(len(s) for s in self._starts))

    def add(self, episode: Episode) -> None:
        problems = episode.problems(self.obs_dim, self.act_dim)
        if problems:
            raise DcwmError(f"cannot replay episode: {problems[0]}")
        T = episode.length
        rewards = episode.rewards.astype(np.float32)
        term = episode.terminations.astype(bool)
        t = np.arange(T)
        m = np.minimum(self.n_step, T - t)  # steps until the bootstrap state, never past the episode end
        powers = self.gamma ** np.arange(self.n_step)
        padded = np.concatenate([rewards, np.zeros(self.n_step, np.float32)])
        window = np.lib.stride_tricks.sliding_window_view(padded, self.n_step)[:T]
        mask = np.arange(self.n_step)[None, :] < m[:, None]
        ret = (window * powers * mask).sum(1)
        terminated_within = np.zeros(T, bool)
        if term.any():
            terminated_within = t + m >= T  # the only terminal step is the last one
            terminated_within &= term[-1]
        disc = np.where(terminated_within, 0.0, self.gamma**m)
        self._obs.append(episode.observations.astype(np.float32))
        self._act.append(episode.actions.astype(np.float32))
        self._rew.append(rewards)
        self._term.append(term)
        self._ret.append(ret.astype(np.float32))
        self._disc.append(disc.astype(np.float32))
        self._next.append((self._obs_rows + t + m).astype(np.int64))
        if T >= self.horizon:
            s = np.arange(T - self.horizon + 1)
            self._starts.append(np.stack([self._obs_rows + s, self._step_rows + s], 1))
            self._slice_return.append(np.full(len(s), rewards.sum(), np.float32))
        self.best_return = max(self.best_return, float(rewards.sum()))
        self._obs_rows += T + 1
        self._step_rows += T
        self.episodes += 1
        self._dirty = True

    def _consolidate(self) -> None:
        if not self._dirty:
            return
        self.arrays = _Pooled.of([self])
        self._dirty = False

    def sample(self, batch_size: int, rng: np.random.Generator) -> Batch:
        self._consolidate()
        if self.arrays.num_slices == 0:
            raise DcwmError(f"replay holds no episode of at least {self.horizon} steps")
        return self.arrays.gather(rng.integers(0, self.arrays.num_slices, batch_size), self.horizon)

    def obs_stats(self) -> tuple[np.ndarray, np.ndarray]:
        """Per-dimension mean and std of every stored observation (for input normalisation)."""
        self._consolidate()
        return self.arrays.obs.mean(0), self.arrays.obs.std(0)

    def state_arrays(self) -> dict[str, np.ndarray]:
        """Everything needed to rebuild this buffer exactly (saved inside online checkpoints)."""
        self._consolidate()
        lengths = np.array([len(a) for a in self._act], dtype=np.int64)
        return {
            "obs": self.arrays.obs,
            "act": self.arrays.act,
            "rew": self.arrays.rew,
            "term": np.concatenate(self._term) if self._term else np.zeros(0, bool),
            "lengths": lengths,
        }

    def load_state_arrays(self, arrays: dict[str, np.ndarray]) -> None:
        o = s = 0
        for T in arrays["lengths"].tolist():
            term = arrays["term"][s : s + T]
            ep = Episode(
                arrays["obs"][o : o + T + 1],
                arrays["act"][s : s + T],
                arrays["rew"][s : s + T],
                term,
                ~term & (np.arange(T) == T - 1),
                np.zeros(T, bool),
            )
            self.add(ep)
            o += T + 1
            s += T


TASK_SAMPLING = ("balanced", "proportional")


class TaskMixture:
    """Several tasks' buffers drawn from as one. `balanced`: every task an equal share of each batch, whatever its
    data's size (TD-MPC2 samples its pooled data uniformly, so a task with 10x the data gets 10x the updates);
    `proportional`: shares by each buffer's horizon slices, as one pooled buffer would. A share that does not divide
    the batch goes, one row at a time, to tasks drawn with the leftover fractions as weights."""

    def __init__(self, buffers: list[ReplayBuffer], sampling: str = "balanced") -> None:
        if sampling not in TASK_SAMPLING:
            raise ValueError(f"sampling must be one of {TASK_SAMPLING}, got {sampling!r}")
        if not buffers:
            raise ValueError("a TaskMixture needs at least one buffer")
        self.buffers, self.sampling = list(buffers), sampling
        self._pooled: _Pooled | None = None
        self._pooled_at: tuple[int, ...] = ()  # each buffer's episode count when pooled
        self._slices = np.zeros(0, np.int64)  # each buffer's horizon slices when pooled

    def __len__(self) -> int:
        return sum(len(b) for b in self.buffers)

    @property
    def num_slices(self) -> int:
        return sum(b.num_slices for b in self.buffers)

    def shares(self, batch_size: int, rng: np.random.Generator) -> np.ndarray:
        """How many rows of a batch each buffer gives."""
        self._pool()
        slices = self._slices.astype(np.float64)
        weights = (
            (slices > 0) / max((slices > 0).sum(), 1) if self.sampling == "balanced" else slices / max(slices.sum(), 1)
        )
        exact = batch_size * weights
        counts = np.floor(exact).astype(np.int64)
        left = int(batch_size - counts.sum())
        if left:
            frac = exact - counts
            counts[rng.choice(len(counts), left, replace=False, p=frac / frac.sum())] += 1
        return counts

    def _pool(self) -> _Pooled:
        """Every buffer's episodes in one set of arrays (rebuilt when a buffer has grown): a batch is one gather,
        not one per task."""
        at = tuple(b.episodes for b in self.buffers)
        if self._pooled is None or at != self._pooled_at:
            self._pooled, self._pooled_at = _Pooled.of(self.buffers), at
            self._slices = np.array([b.num_slices for b in self.buffers], np.int64)
        return self._pooled

    def sample(self, batch_size: int, rng: np.random.Generator) -> Batch:
        pooled = self._pool()
        if pooled.num_slices == 0:
            raise DcwmError("replay holds no episode long enough for a horizon slice")
        counts, slices = self.shares(batch_size, rng), self._slices
        owner = np.repeat(np.arange(len(self.buffers)), counts)  # each row's buffer, in buffer order
        rows = (np.cumsum(slices) - slices)[owner] + rng.integers(0, slices[owner])  # a slice of its buffer, uniformly
        return pooled.gather(rows, self.buffers[0].horizon)

    def obs_stats(self) -> tuple[np.ndarray, np.ndarray]:
        """Per-dimension mean and std of every task's stored observations."""
        obs = self._pool().obs
        return obs.mean(0), obs.std(0)
