"""Merge datasets of the same environment and protocol into one, episodes kept whole and in order.

Datasets merge only when their episodes mean the same thing: same environment, sizes, cameras, image
size, action repeat, control rate, episode limit and protocol. Policies may differ (that is the point
of merging scripted, noisy and agent data); each episode already records its own policy and seed, and
the merged metadata lists the distinct source policies.
"""

from __future__ import annotations

import dataclasses
import json
from collections.abc import Callable, Iterator
from pathlib import Path

import yaml

from dcwm_pipeline.data import DatasetMetadata, DatasetReader, Episode, dataset_format, open_dataset
from dcwm_pipeline.data.convert import (
    ConvertResult,
    checked_episodes,
    format_for_path,
    write_dataset,
)
from dcwm_pipeline.data.files import check_output
from dcwm_pipeline.errors import DcwmError

MUST_AGREE = (
    "env_id",
    "suite",
    "task",
    "obs_dim",
    "act_dim",
    "action_repeat",
    "control_freq",
    "max_episode_steps",
    "has_success",
    "cameras",
    "image_size",
    "env_config",
    "schema_version",
)


def merged_metadata(metadatas: list[DatasetMetadata], names: list[str]) -> DatasetMetadata:
    """One metadata for all sources, or a one-line DcwmError naming the first field that differs."""
    first = metadatas[0]
    for md, name in zip(metadatas[1:], names[1:]):
        for key in MUST_AGREE:
            if getattr(md, key) != getattr(first, key):
                raise DcwmError(
                    f"cannot merge {name} into {names[0]}: {key} differs ({getattr(md, key)!r} vs "
                    f"{getattr(first, key)!r})"
                )
    policies = list({json.dumps(md.policy, sort_keys=True): md.policy for md in metadatas}.values())
    policy = policies[0] if len(policies) == 1 else {"policy": "mixed", "sources": policies}
    seeds = {md.seed for md in metadatas}
    return dataclasses.replace(first, policy=policy, seed=first.seed if len(seeds) == 1 else None)


def merge_datasets(
    sources: list[str | Path],
    out: Path,
    fmt: str | None = None,
    overwrite: bool = False,
    on_episode: Callable[[int, Episode], None] | None = None,
    force: bool = False,
) -> ConvertResult:
    """Write every episode of every source, in order, as one new dataset; an episode `validate` would report stops
    it (no output is left) unless `force`, as in a conversion.

    The format is `fmt`, else the one `out`'s suffix names (.hdf5, .mcap, .lerobot), else the first source's.
    """
    if len(sources) < 2:
        raise DcwmError("merge needs at least two datasets")
    check_output(Path(out), overwrite, [Path(str(s)) for s in sources])
    readers: list[DatasetReader] = []
    try:
        for src in sources:
            readers.append(open_dataset(src))
        names = [str(s) for s in sources]
        metadata = merged_metadata([r.metadata for r in readers], names)
        config_text = yaml.safe_dump(
            {"merged": [{"source": n, "episodes": len(r), "config": r.config_text} for n, r in zip(names, readers)]},
            sort_keys=False,
        )

        def episodes() -> Iterator[Episode]:
            for reader, name in zip(readers, names):
                yield from (iter(reader) if force else checked_episodes(reader, name))

        fmt = fmt or format_for_path(Path(out)) or dataset_format(readers[0])
        return write_dataset(episodes(), fmt, Path(out), metadata, config_text, overwrite, on_episode)
    finally:
        for reader in readers:
            reader.close()
