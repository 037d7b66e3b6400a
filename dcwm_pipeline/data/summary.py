"""Whole-dataset summaries and validation, format-independent (used by `dcwm datasets inspect/validate`)."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from dcwm_pipeline.data import DatasetReader, Episode, dataset_format
from dcwm_pipeline.errors import DamagedDataError


def dataset_size(path: Path) -> int:
    """Bytes on disk of a dataset file, or of every file in a dataset folder (LeRobot)."""
    path = Path(path)
    if path.is_dir():
        return sum(p.stat().st_size for p in path.rglob("*") if p.is_file())
    return path.stat().st_size


def interrupted_note(reader: DatasetReader) -> str | None:
    """Why the writer did not finish, or None for a cleanly closed dataset."""
    if reader.complete:
        return None
    reason = getattr(reader, "truncated_reason", None)
    why = f": {reason}" if reason else ""
    return f"the writer did not finish (killed or crashed{why}); every finished episode is readable"


@dataclass
class DatasetSummary:
    path: Path
    format: str
    size_bytes: int
    complete: bool
    episodes: int
    steps: int
    success_any: float
    success_final: float
    return_mean: float  # over the episodes whose return is finite
    return_std: float
    length_min: int
    length_max: int
    observation_shape: list[int]
    action_shape: list[int]
    image_shapes: dict[str, list[int]]
    metadata: dict[str, Any]
    note: str | None = None
    problems: list[str] = field(default_factory=list)  # what `validate` would report, its pixel checks aside
    nonfinite_returns: int = 0  # episodes whose rewards hold inf or NaN (a problem too): left out of the return's mean

    @property
    def valid(self) -> bool:
        return not self.problems

    def to_dict(self) -> dict[str, Any]:
        d = dict(self.__dict__)
        d["path"] = str(self.path)
        d["valid"] = self.valid
        return d


def summarize(reader: DatasetReader) -> DatasetSummary:
    """What a dataset holds, checked as `validate` checks it (so a summary does not pass off invalid episodes as
    fine) but reading no frame: frame sizes come from their headers or declared shapes, pixels are left to validate."""
    import json

    lengths, returns, s_any, s_final = [], [], [], []
    image_shapes: dict[str, list[int]] = {}

    def visit(ep: Episode, frame_shapes: dict[str, tuple[int, ...]]) -> None:
        lengths.append(ep.length)
        returns.append(ep.total_return)
        s_any.append(ep.success_any)
        s_final.append(ep.success_final)
        if not image_shapes:
            image_shapes.update({cam: list(shape[1:]) for cam, shape in frame_shapes.items()})

    report = validate(reader, decode_images=False, visit=visit)
    md = reader.metadata
    n = len(lengths)
    finite = [r for r in returns if np.isfinite(r)]
    return DatasetSummary(
        path=reader.path,
        format=dataset_format(reader),
        size_bytes=dataset_size(reader.path),
        complete=reader.complete,
        episodes=n,
        steps=int(sum(lengths)),
        success_any=float(np.mean(s_any)) if n else 0.0,
        success_final=float(np.mean(s_final)) if n else 0.0,
        return_mean=float(np.mean(finite)) if finite else 0.0,
        return_std=float(np.std(finite)) if finite else 0.0,
        length_min=min(lengths, default=0),
        length_max=max(lengths, default=0),
        observation_shape=[md.obs_dim],
        action_shape=[md.act_dim],
        image_shapes=image_shapes,
        metadata=json.loads(md.to_json()),
        note=interrupted_note(reader),
        problems=report.problems,
        nonfinite_returns=n - len(finite),
    )


@dataclass
class ValidationReport:
    episodes: int = 0
    steps: int = 0
    problems: list[str] = field(default_factory=list)
    warnings: list[str] = field(default_factory=list)

    @property
    def ok(self) -> bool:
        return not self.problems


def validate(
    reader: DatasetReader,
    decode_images: bool = True,
    visit: Callable[[Episode, dict[str, tuple[int, ...]]], None] | None = None,
) -> ValidationReport:
    """Check every field of every episode against the dataset metadata, plus episode boundaries.

    Frame sizes are checked from headers (or declared shapes) before any frame is decoded, and frames of the wrong
    size are never decoded; `decode_images=False` decodes none (what `inspect` checks). `visit(episode, frame_shapes)`
    sees each readable episode. Open the reader with `allow_damaged=True` so that a damaged file is reported here,
    as problems.
    """
    report = ValidationReport()
    md = reader.metadata
    if md.obs_dim < 1 or md.act_dim < 1:
        report.problems.append(f"metadata has obs_dim={md.obs_dim}, act_dim={md.act_dim}")
    note = interrupted_note(reader)
    if note:
        report.warnings.append(note)
    for name in getattr(reader, "incomplete_groups", []):
        report.warnings.append(f"{name} was being written when the writer stopped; it is skipped")
    undigested = getattr(reader, "undigested", [])
    if undigested:
        report.warnings.append(
            f"{len(undigested)} episodes carry no sha256 digests (written by an older dcwm), so damage inside their "
            "arrays cannot be detected"
        )
    damaged = getattr(reader, "damaged", [])
    report.problems += [f"damaged: {problem}" for problem in damaged]
    if len(reader) == 0 and not damaged:
        report.problems.append("dataset holds no episodes")
    for i in range(len(reader)):
        try:
            frame_shapes = reader.frame_shapes(i)
            decode = decode_images and not md.frame_problems(frame_shapes)
            ep = reader.episode(i, images=decode)
        except DamagedDataError as exc:
            report.problems.append(f"damaged: {exc.problem}")
            continue
        report.episodes += 1
        report.steps += ep.length
        for problem in md.episode_problems(ep, None if decode else frame_shapes):
            report.problems.append(f"episode {i}: {problem}")
        if visit is not None:
            visit(ep, frame_shapes)
    return report
