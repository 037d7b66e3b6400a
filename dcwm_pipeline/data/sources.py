"""Load one or more datasets for training: agree on sizes, reject bad data, record provenance.

Datasets of several tasks load together (a multi-task agent learns them all) when they share one observation and
action size and one action repeat; sizes that differ (DMControl beside MetaWorld) are refused: nothing pads them."""

from __future__ import annotations

import hashlib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from dcwm_pipeline.data import open_dataset
from dcwm_pipeline.data.episode import DatasetMetadata, Episode
from dcwm_pipeline.errors import DcwmError


def content_hash(path: Path) -> str:
    """sha256 of a file, or of every file of a folder (sorted relative paths and bytes)."""
    h = hashlib.sha256()
    files = [path] if path.is_file() else sorted(p for p in path.rglob("*") if p.is_file())
    for f in files:
        if path.is_dir():
            h.update(str(f.relative_to(path)).encode())
        with open(f, "rb") as fh:
            for block in iter(lambda: fh.read(1 << 20), b""):
                h.update(block)
    return h.hexdigest()


@dataclass
class LoadedDatasets:
    metadata: DatasetMetadata  # of the first dataset; the others agree on sizes and protocol
    episodes: list[Episode]
    records: list[dict[str, Any]]  # path, episodes, steps, sha256, env_id: what a checkpoint learned from
    episode_tasks: list[str] = field(default_factory=list)  # each episode's env id

    @property
    def tasks(self) -> tuple[str, ...]:
        """The datasets' tasks (env ids) in the order they first appear."""
        return tuple(dict.fromkeys(self.episode_tasks))

    def episodes_of(self, task: str) -> list[Episode]:
        return [ep for ep, t in zip(self.episodes, self.episode_tasks) if t == task]


def load_datasets(
    paths: list[str | Path], expect_env: str | None = None, expect_dims: tuple[int, int] | None = None
) -> LoadedDatasets:
    if not paths:
        raise DcwmError("give at least one --dataset")
    first: DatasetMetadata | None = None
    episodes: list[Episode] = []
    episode_tasks: list[str] = []
    records = []
    for raw in paths:
        with open_dataset(raw) as reader:
            md = reader.metadata
            path = Path(reader.path)
            if first is None:
                first = md
            elif (md.obs_dim, md.act_dim) != (first.obs_dim, first.act_dim):
                raise DcwmError(
                    f"cannot train on {raw} ({md.env_id}: obs {md.obs_dim}, action {md.act_dim}) beside {paths[0]} "
                    f"({first.env_id}: obs {first.obs_dim}, action {first.act_dim}): datasets of different "
                    "observation or action sizes cannot be mixed (no padding)"
                )
            elif md.action_repeat != first.action_repeat:
                raise DcwmError(f"{raw} uses action repeat {md.action_repeat}, {paths[0]} uses {first.action_repeat}")
            if expect_env is not None and md.env_id != expect_env:
                raise DcwmError(f"{raw} is from {md.env_id}, expected {expect_env}")
            if expect_dims is not None and (md.obs_dim, md.act_dim) != expect_dims:
                raise DcwmError(
                    f"{raw}: sizes ({md.obs_dim}, {md.act_dim}) do not fit the task/checkpoint {expect_dims}"
                )
            if len(reader) == 0:
                raise DcwmError(f"{raw} holds no episodes")
            steps = 0
            for i in range(len(reader)):
                # state-based training never looks at a frame: none is decoded, their sizes come from headers
                frame_shapes = reader.frame_shapes(i)
                ep = reader.episode(i, images=False)
                problems = md.episode_problems(ep, frame_shapes)
                if problems:
                    raise DcwmError(f"{raw}: episode {i}: {problems[0]}")
                episodes.append(ep)
                episode_tasks.append(md.env_id)
                steps += ep.length
            records.append(
                {
                    "path": str(path.resolve()),
                    "env_id": md.env_id,
                    "episodes": len(reader),
                    "steps": steps,
                    "sha256": content_hash(path),
                }
            )
    assert first is not None
    return LoadedDatasets(first, episodes, records, episode_tasks)
