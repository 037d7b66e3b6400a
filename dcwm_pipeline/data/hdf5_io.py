"""Minari-style HDF5 datasets: one `episode_<i>` group per episode, metadata as root attributes.

Layout (readable with plain h5py):
    /                      attrs: metadata (JSON), config (YAML text), total_episodes, total_steps, complete
    /episode_<i>/observations [T+1, obs_dim] f32     /episode_<i>/actions [T, act_dim] f32
                 rewards, terminations, truncations [T]; infos/success [T]; images/<camera> [T+1, H, W, 3] u8
                 attrs: index, length, seed, info (JSON), complete (written last)

Crash safety: every episode is written whole (block writes, not row appends) and the file is flushed
after it; the group's `complete` attribute is set last. After a `kill -9` the file holds every finished
episode, the reader skips a half-written one, and `validate` reports the file as interrupted.
"""

from __future__ import annotations

import json
from collections.abc import Iterator
from pathlib import Path

import h5py
import numpy as np

from dcwm_pipeline.data.episode import DatasetMetadata, Episode, episode_from_arrays
from dcwm_pipeline.data.files import prepare_output
from dcwm_pipeline.errors import DcwmError

HDF5_MAGIC = b"\x89HDF\r\n\x1a\n"
_FLOAT_FILTERS = {"compression": "gzip", "compression_opts": 4, "shuffle": True}
_IMAGE_FILTERS = {"compression": "gzip", "compression_opts": 1}


class HDF5Writer:
    """Appends episodes to a new HDF5 dataset; `close()` marks the dataset complete."""

    extension = ".hdf5"

    def __init__(self, path: Path, metadata: DatasetMetadata, config_text: str = "", overwrite: bool = False) -> None:
        self.path = prepare_output(Path(path), overwrite)
        self.metadata = metadata
        try:
            self._file = h5py.File(self.path, "w")
        except OSError as exc:
            raise DcwmError(f"cannot create {self.path}: {exc}") from None
        attrs = self._file.attrs
        attrs["metadata"] = metadata.to_json()
        attrs["config"] = config_text
        attrs["format"] = "dcwm-hdf5"
        attrs["total_episodes"] = 0
        attrs["total_steps"] = 0
        attrs["complete"] = False
        self._episodes = 0
        self._steps = 0
        self._file.flush()

    def write(self, episode: Episode) -> None:
        episode.check(self.metadata.obs_dim, self.metadata.act_dim, where=f"episode {self._episodes}")
        group = self._file.create_group(f"episode_{self._episodes}")
        T = episode.length

        def put(parent: h5py.Group, name: str, data: np.ndarray, **filters) -> None:
            chunks = (min(len(data), 1024), *data.shape[1:]) if data.ndim > 0 and len(data) else None
            parent.create_dataset(name, data=data, chunks=chunks, **filters)

        put(group, "observations", episode.observations, **_FLOAT_FILTERS)
        put(group, "actions", episode.actions, **_FLOAT_FILTERS)
        put(group, "rewards", episode.rewards, **_FLOAT_FILTERS)
        put(group, "terminations", episode.terminations)
        put(group, "truncations", episode.truncations)
        put(group.create_group("infos"), "success", episode.success)
        if episode.images:
            images = group.create_group("images")
            for cam, frames in episode.images.items():
                images.create_dataset(cam, data=frames, chunks=(1, *frames.shape[1:]), **_IMAGE_FILTERS)
        group.attrs["index"] = self._episodes
        group.attrs["length"] = T
        group.attrs["seed"] = int(episode.info.get("seed", -1))
        group.attrs["info"] = json.dumps(episode.info, sort_keys=True)
        group.attrs["complete"] = True
        self._episodes += 1
        self._steps += T
        self._file.attrs["total_episodes"] = self._episodes
        self._file.attrs["total_steps"] = self._steps
        self._file.flush()

    def close(self) -> None:
        if self._file.id.valid:
            self._file.attrs["complete"] = True
            self._file.close()

    def __enter__(self) -> HDF5Writer:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


class HDF5Reader:
    """Reads a dcwm HDF5 dataset; corrupt, truncated or foreign files raise a one-line DcwmError."""

    def __init__(self, path: Path) -> None:
        self.path = Path(path)
        with open(self.path, "rb") as fh:
            if fh.read(8) != HDF5_MAGIC:
                raise DcwmError(f"{self.path} is not an HDF5 file")
        try:
            self._file = h5py.File(self.path, "r")
        except OSError as exc:
            raise DcwmError(f"{self.path} is a corrupt or truncated HDF5 file ({str(exc).split(';')[0]})") from None
        attrs = self._file.attrs
        if "metadata" not in attrs:
            self._file.close()
            raise DcwmError(f"{self.path} is HDF5 but not a dcwm dataset (no 'metadata' attribute)")
        self.metadata = DatasetMetadata.from_json(_text(attrs["metadata"]), where=str(self.path))
        self.config_text = _text(attrs.get("config", ""))
        self.complete = bool(attrs.get("complete", False))
        self._names: list[str] = []
        self.incomplete_groups: list[str] = []
        groups = [k for k in self._file.keys() if k.startswith("episode_")]
        for name in sorted(groups, key=_episode_number):
            try:
                ok = bool(self._file[name].attrs.get("complete", False))
            except (OSError, KeyError, RuntimeError):
                ok = False
            (self._names if ok else self.incomplete_groups).append(name)

    def __len__(self) -> int:
        return len(self._names)

    def episode(self, index: int) -> Episode:
        name = self._names[index]
        try:
            group = self._file[name]
            arrays = {k: group[k][()] for k in ("observations", "actions", "rewards", "terminations", "truncations")}
            arrays["success"] = group["infos/success"][()]
            images = {cam: ds[()] for cam, ds in group["images"].items()} if "images" in group else {}
            info = json.loads(_text(group.attrs.get("info", "{}")))
        except (OSError, KeyError, RuntimeError, ValueError) as exc:
            raise DcwmError(f"{self.path}: {name} is corrupt ({str(exc).split(';')[0]})") from None
        return episode_from_arrays(arrays, images, info)

    def __iter__(self) -> Iterator[Episode]:
        for i in range(len(self)):
            yield self.episode(i)

    def close(self) -> None:
        self._file.close()

    def __enter__(self) -> HDF5Reader:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def _text(value) -> str:
    return value.decode() if isinstance(value, bytes) else str(value)


def _episode_number(name: str) -> int:
    try:
        return int(name.split("_", 1)[1])
    except ValueError:
        return -1
