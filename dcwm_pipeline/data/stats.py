"""Per-feature statistics of a dataset and its episode-length and success histograms.

What a user checks before training on data: value ranges and scales per dimension (normalisation,
stuck or constant sensors), how long episodes are, and how often and how early the policy succeeds.
Sums are accumulated in float64 one episode at a time, so memory stays at one episode.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from dcwm_pipeline.data import DatasetReader
from dcwm_pipeline.data.files import save_figure
from dcwm_pipeline.errors import DcwmError


class _Moments:
    """Running count, sum, sum of squares, min and max per trailing dimension."""

    def __init__(self) -> None:
        self.n = 0
        self.sum = self.sumsq = self.min = self.max = None

    def add(self, x: np.ndarray) -> None:
        x = np.asarray(x, dtype=np.float64).reshape(-1, x.shape[-1] if x.ndim > 1 else 1)
        if not len(x):
            return
        s, ss, lo, hi = x.sum(0), np.square(x).sum(0), x.min(0), x.max(0)
        if self.sum is None:
            self.sum, self.sumsq, self.min, self.max = s, ss, lo, hi
        else:
            self.sum, self.sumsq = self.sum + s, self.sumsq + ss
            self.min, self.max = np.minimum(self.min, lo), np.maximum(self.max, hi)
        self.n += len(x)

    def result(self) -> dict[str, Any]:
        if not self.n:
            return {"count": 0, "mean": [], "std": [], "min": [], "max": []}
        mean = self.sum / self.n
        std = np.sqrt(np.maximum(self.sumsq / self.n - mean**2, 0.0))
        return {
            "count": self.n,
            "mean": mean.tolist(),
            "std": std.tolist(),
            "min": self.min.tolist(),
            "max": self.max.tolist(),
        }


@dataclass
class DatasetStats:
    features: dict[str, dict[str, Any]]  # name -> count, mean, std, min, max (one entry per dimension/channel)
    lengths: list[int] = field(default_factory=list)
    success_any: list[bool] = field(default_factory=list)
    success_final: list[bool] = field(default_factory=list)
    first_success: list[int | None] = field(default_factory=list)  # step of the first success, None if never

    def to_dict(self) -> dict[str, Any]:
        return dict(self.__dict__)


def dataset_stats(reader: DatasetReader) -> DatasetStats:
    """Mean/std/min/max of every feature (images per RGB channel, in pixel units 0–255) and per-episode facts."""
    moments = {name: _Moments() for name in ("observations", "actions", "rewards")}
    for cam in reader.metadata.cameras:
        moments[f"images/{cam}"] = _Moments()
    stats = DatasetStats(features={})
    for i in range(len(reader)):
        ep = reader.episode(i)
        problems = reader.metadata.episode_problems(ep)
        if problems:  # statistics of arrays that disagree with the metadata would not be statistics of the dataset
            raise DcwmError(f"{reader.path}: episode {i}: {problems[0]}; `dcwm datasets validate` lists every problem")
        moments["observations"].add(ep.observations)
        moments["actions"].add(ep.actions)
        moments["rewards"].add(ep.rewards)
        for cam, frames in ep.images.items():
            moments[f"images/{cam}"].add(frames.reshape(-1, frames.shape[-1]))
        stats.lengths.append(ep.length)
        stats.success_any.append(ep.success_any)
        stats.success_final.append(ep.success_final)
        stats.first_success.append(int(np.argmax(ep.success)) if ep.success_any else None)
    stats.features = {name: m.result() for name, m in moments.items()}
    return stats


def _integer_bins(values: np.ndarray) -> np.ndarray | int:
    """One bin per integer when the range is small (so bars sit on whole steps), else 30 bins."""
    lo, hi = int(values.min()), int(values.max())
    return np.arange(lo, hi + 2) - 0.5 if hi - lo < 60 else 30


def plot_histograms(stats: DatasetStats, out: Path, title: str) -> list[Path]:
    """Write episode_lengths.png and success.png into `out`; returns their paths."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out.mkdir(parents=True, exist_ok=True)
    paths = [out / "episode_lengths.png", out / "success.png"]
    fig, ax = plt.subplots(figsize=(6, 4))
    lengths = np.asarray(stats.lengths)
    ax.hist(lengths, bins=_integer_bins(lengths), color="tab:blue")
    ax.set(xlabel="episode length (agent steps)", ylabel="episodes", title=f"{title}: {len(lengths)} episodes")
    fig.tight_layout()
    save_figure(fig, paths[0])
    plt.close(fig)

    fig, (left, right) = plt.subplots(1, 2, figsize=(10, 4))
    n = len(stats.success_any)
    counts = [sum(stats.success_any), sum(stats.success_final)]
    left.bar(["success_any", "success_final"], counts, color=["tab:green", "tab:olive"])
    for x, c in enumerate(counts):
        left.text(x, c, f"{c / n:.0%}" if n else "–", ha="center", va="bottom")
    left.set(ylabel="episodes", ylim=(0, max(n, 1) * 1.1), title=f"success over {n} episodes")
    first = [s for s in stats.first_success if s is not None]
    if first:
        right.hist(first, bins=_integer_bins(np.asarray(first)), color="tab:green")
    right.set(xlabel="step of first success", ylabel="episodes", title=f"first success ({len(first)} of {n} episodes)")
    fig.suptitle(title)
    fig.tight_layout()
    save_figure(fig, paths[1])
    plt.close(fig)
    return paths
