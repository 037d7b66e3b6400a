"""Datasets: the canonical Episode, and readers/writers for HDF5, MCAP, LeRobot v3 and Minari chosen by file type."""

from __future__ import annotations

from pathlib import Path
from typing import Protocol

from dcwm_pipeline.data.episode import DatasetMetadata, Episode
from dcwm_pipeline.data.hdf5_io import HDF5_MAGIC, HDF5Reader, HDF5Writer
from dcwm_pipeline.data.lerobot_io import LeRobotReader, LeRobotWriter, is_lerobot_folder
from dcwm_pipeline.data.mcap_io import MCAP_MAGIC, MCAPReader, MCAPWriter
from dcwm_pipeline.data.minari_io import MinariReader, MinariWriter, is_minari_folder
from dcwm_pipeline.errors import DcwmError

FORMATS = {"hdf5": HDF5Writer, "mcap": MCAPWriter, "lerobot": LeRobotWriter, "minari": MinariWriter}

__all__ = [
    "Episode",
    "DatasetMetadata",
    "DatasetReader",
    "EpisodeWriter",
    "FORMATS",
    "open_dataset",
    "create_writer",
    "parse_formats",
    "dataset_format",
    "HDF5Reader",
    "HDF5Writer",
    "MCAPReader",
    "MCAPWriter",
    "LeRobotReader",
    "LeRobotWriter",
    "MinariReader",
    "MinariWriter",
]


class EpisodeWriter(Protocol):
    path: Path
    extension: str

    def write(self, episode: Episode) -> None: ...

    def close(self, complete: bool = True) -> None: ...  # complete=False: the producer stopped early


class DatasetReader(Protocol):
    path: Path
    metadata: DatasetMetadata
    config_text: str
    complete: bool

    def __len__(self) -> int: ...

    def episode(self, index: int, images: bool = True) -> Episode: ...  # images=False: no frame is read or decoded

    def frame_shapes(self, index: int) -> dict[str, tuple[int, ...]]: ...  # camera → [n, H, W, 3], no pixel decoded

    def close(self) -> None: ...


def parse_formats(text: str) -> list[str]:
    """'hdf5,mcap' → ['hdf5', 'mcap'], rejecting unknown or repeated names."""
    names = [n.strip().lower() for n in text.split(",") if n.strip()]
    unknown = [n for n in names if n not in FORMATS]
    if not names or unknown:
        raise DcwmError(f"unknown format {', '.join(unknown) or repr(text)}; choose from {', '.join(FORMATS)}")
    return list(dict.fromkeys(names))


def create_writer(
    fmt: str, path: Path, metadata: DatasetMetadata, config_text: str = "", overwrite: bool = False
) -> EpisodeWriter:
    return FORMATS[fmt](path, metadata, config_text=config_text, overwrite=overwrite)


def dataset_format(reader: DatasetReader) -> str:
    """'hdf5', 'mcap', 'lerobot' or 'minari' for an open reader."""
    return {HDF5Reader: "hdf5", MCAPReader: "mcap", LeRobotReader: "lerobot", MinariReader: "minari"}.get(
        type(reader), "unknown"
    )


def open_dataset(path: str | Path, recover: bool = False, allow_damaged: bool = False) -> DatasetReader:
    """Open a dataset of any supported format: a file by its magic bytes (not its extension), a LeRobot
    v3.0 or Minari folder by its layout, `hf://USER/NAME[@REVISION]` by pulling it from the Hub once into the cache.

    `recover=True` keeps the intact episodes of a file cut inside a record (MCAP); HDF5 files either open
    or are refused, since HDF5 keeps its index at the end. A damaged HDF5 (finished episodes that no longer
    read back as written) is refused unless `allow_damaged`, with which `validate` lists the damage.
    """
    from dcwm_pipeline.data.hub import is_hub_path, resolve_hub_path

    if is_hub_path(path):
        path = resolve_hub_path(str(path))
    path = Path(path)
    if not path.exists():
        raise DcwmError(f"dataset not found: {path}")
    if not path.is_dir():
        from dcwm_pipeline.data.schema import regular_file

        regular_file(path, "a dataset")  # a FIFO named x.hdf5 would block the read below forever
    if path.is_dir():
        if is_minari_folder(path):  # before LeRobot's test: a Minari folder has a data/ too
            return MinariReader(path)
        if is_lerobot_folder(path):
            return LeRobotReader(path)
        raise DcwmError(
            f"{path} is a folder but not a LeRobot dataset (no meta/ or data/) nor a Minari one (no "
            "data/metadata.json); give an .hdf5 or .mcap file"
        )
    try:
        with open(path, "rb") as fh:
            head = fh.read(8)
    except OSError as exc:
        raise DcwmError(f"cannot read {path}: {exc.strerror}") from None
    if head == HDF5_MAGIC:
        return HDF5Reader(path, allow_damaged=allow_damaged)
    if head == MCAP_MAGIC:
        return MCAPReader(path, recover=recover)
    if not head:
        raise DcwmError(f"{path} is empty")
    raise DcwmError(f"{path} is neither an HDF5 nor an MCAP dataset (nor a LeRobot folder)")
