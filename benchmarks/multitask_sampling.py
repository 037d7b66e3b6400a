"""Multi-task batches: one gather over the pooled tasks (TaskMixture.sample) against one sample per task and a
concatenation (how TaskMixture drew batches before it pooled its buffers), side by side in one process, at MT10 and
MT50 sizes; and the memory the buffers of MT50's weak-regime data take (5,000 episodes).

    OMP_NUM_THREADS=1 python benchmarks/multitask_sampling.py                 # 10 and 50 tasks, 100 episodes each
    OMP_NUM_THREADS=1 python benchmarks/multitask_sampling.py --tasks 50 --episodes 100 --batches 300

Each task's episodes are MetaWorld-sized (39-dim observations, 4-dim actions, 250 agent steps: 500 env steps at
action repeat 2); the slices are the `small` preset's (horizon 5, 3-step returns, batch 256). The two ways are timed
in alternating rounds, so a busy machine slows both alike; the ratio is what to read.
"""

from __future__ import annotations

import argparse
import resource
import time

import numpy as np

from dcwm_pipeline.data.episode import Episode
from dcwm_pipeline.data.replay import ReplayBuffer, TaskMixture, concat_batches


def episode(rng: np.random.Generator, steps: int) -> Episode:
    ends = np.arange(steps) == steps - 1
    return Episode(
        rng.standard_normal((steps + 1, 39)).astype(np.float32),
        rng.uniform(-1, 1, (steps, 4)).astype(np.float32),
        rng.standard_normal(steps).astype(np.float32),
        np.zeros(steps, bool),
        ends,
        np.zeros(steps, bool),
    )


def per_task_batch(mixture: TaskMixture, size: int, rng: np.random.Generator):
    """A batch drawn as before pooling: each buffer's share sampled from it, then the parts concatenated."""
    parts = [b.sample(int(n), rng) for b, n in zip(mixture.buffers, mixture.shares(size, rng)) if n > 0]
    return concat_batches(parts)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--tasks", default="10,50", help="comma-separated task counts")
    ap.add_argument("--episodes", type=int, default=100, help="episodes per task (the weak regime collects 100)")
    ap.add_argument("--steps", type=int, default=250, help="agent steps per episode")
    ap.add_argument("--batches", type=int, default=200, help="batches per way per task count")
    ap.add_argument("--batch-size", type=int, default=256)
    args = ap.parse_args()
    rng = np.random.default_rng(0)
    print(
        f"{'tasks':>5} {'episodes':>8} {'per task + concat (ms)':>23} {'pooled gather (ms)':>19} {'ratio':>6}  (a "
        "batch)"
    )
    for k in (int(t) for t in args.tasks.split(",")):
        before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
        buffers = []
        for task in range(k):
            buf = ReplayBuffer(39, 4, horizon=5, n_step=3, gamma=0.99, task=task)
            for _ in range(args.episodes):
                buf.add(episode(rng, args.steps))
            buffers.append(buf)
        mixture = TaskMixture(buffers)
        mixture.sample(args.batch_size, rng)  # pooled once, as the first batch of a run pools it
        pooled = (resource.getrusage(resource.RUSAGE_SELF).ru_maxrss - before) / 1024
        for b in buffers:
            b.sample(1, rng)  # the per-task arrays the old way gathers from (pretraining no longer builds them)
        times = {"old": 0.0, "new": 0.0}
        for _ in range(args.batches):  # alternating, so both see the same machine
            t = time.perf_counter()
            per_task_batch(mixture, args.batch_size, rng)
            times["old"] += time.perf_counter() - t
            t = time.perf_counter()
            mixture.sample(args.batch_size, rng)
            times["new"] += time.perf_counter() - t
        old, new = (1e3 * times[w] / args.batches for w in ("old", "new"))
        print(
            f"{k:>5} {k * args.episodes:>8} {old:>23.2f} {new:>19.2f} {old / new:>5.1f}x   (the buffers and their "
            f"pool: {pooled:.0f} MB of peak memory)"
        )


if __name__ == "__main__":
    main()
