"""Minari-style HDF5 datasets: one `episode_<i>` group per episode, metadata as root attributes.

Layout (readable with plain h5py):
    /                      attrs: metadata (JSON), config (YAML text), total_episodes, total_steps, complete
    /episode_<i>/observations [T+1, obs_dim] f32     /episode_<i>/actions [T, act_dim] f32
                 rewards, terminations, truncations [T]; infos/success [T]; images/<camera> [T+1, H, W, 3] u8
                 attrs: index, length, seed, info (JSON), sha256 (JSON), complete (written last)

Crash safety: every episode is written whole (block writes, not row appends) and the file is flushed
after it; the group's `complete` attribute is set last. After a `kill -9` the file holds every finished
episode, the reader skips a half-written one, and `validate` reports the file as interrupted.

Damage: `total_episodes` counts the episodes that are on disk (raised only after each one is flushed), and
each finished episode records the sha256 of every dataset and of its info. So a finished episode that no
longer reads back as written (a bad disk, a broken copy, an edit) is told apart from the one a writer was
busy with when it stopped: `validate` reports it as damaged, and readers refuse the file rather than skip
it. Files from before the digests read as before, without that check. Links are never written, and a
soft or external link is never followed. The file is marked complete only when every write succeeded.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
from collections.abc import Iterator
from pathlib import Path

import h5py
import numpy as np

from dcwm_pipeline.data import schema
from dcwm_pipeline.data.episode import DatasetMetadata, Episode, episode_from_arrays
from dcwm_pipeline.data.files import prepare_output
from dcwm_pipeline.errors import DamagedDataError, DcwmError, short

HDF5_MAGIC = b"\x89HDF\r\n\x1a\n"
_FLOAT_FILTERS = {"compression": "gzip", "compression_opts": 4, "shuffle": True}
_IMAGE_FILTERS = {"compression": "gzip", "compression_opts": 1}
_STEP_DATASETS = {
    "observations": "observations",
    "actions": "actions",
    "rewards": "rewards",
    "terminations": "terminations",
    "truncations": "truncations",
    "infos/success": "success",
}
_FLOAT_DATASETS = ("observations", "actions", "rewards")
_SPECS = {path: schema.EPISODE_ARRAYS[field] for path, field in _STEP_DATASETS.items()}


def _datasets(episode: Episode) -> dict[str, np.ndarray]:
    """The datasets of one episode group by their path inside it: what is written, digested and read back."""
    arrays = {path: getattr(episode, field) for path, field in _STEP_DATASETS.items()}
    return arrays | {f"images/{cam}": frames for cam, frames in episode.images.items()}


def _digests(arrays: dict[str, np.ndarray], info: str) -> dict[str, str]:
    """sha256 of each dataset (dtype, shape and bytes) and of the info text, to tell a damaged episode."""
    out = {}
    for path, array in arrays.items():
        array = np.ascontiguousarray(array)
        digest = hashlib.sha256(f"{array.dtype.str}{array.shape}".encode())
        digest.update(array)
        out[path] = digest.hexdigest()
    out["info"] = hashlib.sha256(info.encode()).hexdigest()
    return out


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
        self._failed = False
        self._file.flush()

    def write(self, episode: Episode) -> None:
        self.metadata.check_writable(episode, f"episode {self._episodes}")
        self._check_space(episode)
        self._failed = True  # until this episode is on disk: a write that fails leaves the file unfinished
        group = self._file.create_group(f"episode_{self._episodes}")
        T = episode.length
        arrays = _datasets(episode)
        for path, data in arrays.items():
            if path.startswith("images/"):
                group.create_dataset(path, data=data, chunks=(1, *data.shape[1:]), **_IMAGE_FILTERS)
            else:
                chunks = (min(len(data), 1024), *data.shape[1:]) if data.ndim > 0 and len(data) else None
                group.create_dataset(
                    path, data=data, chunks=chunks, **(_FLOAT_FILTERS if path in _FLOAT_DATASETS else {})
                )
        info = json.dumps(episode.info, sort_keys=True)
        group.attrs["index"] = self._episodes
        group.attrs["length"] = T
        group.attrs["seed"] = int(episode.info.get("seed", -1))
        group.attrs["info"] = info
        group.attrs["sha256"] = json.dumps(_digests(arrays, info), sort_keys=True)
        group.attrs["complete"] = True
        self._file.flush()
        self._episodes += 1  # counted only once it is on disk, so the count never covers an unfinished episode
        try:
            grown = self.path.stat().st_size - getattr(self, "_size_before", 0)
            self._bytes_per_step = max(grown, 1) / (T + 1)
        except OSError:
            pass
        self._steps += T
        self._file.attrs["total_episodes"] = self._episodes
        self._file.attrs["total_steps"] = self._steps
        self._file.flush()
        self._failed = False

    def _check_space(self, episode: Episode) -> None:
        """Refuse an episode the disk may not hold, before HDF5 writes any of it: the HDF5 library does not recover
        from a full disk mid-write (its metadata cache cannot be flushed, and the process may crash at exit), while
        a file refused here stays whole, with every episode before this one."""
        import errno
        import shutil

        # uncompressed; compressed, it is what the last one took
        raw = sum(a.nbytes for a in _datasets(episode).values())
        per_step = getattr(self, "_bytes_per_step", None)
        need = int(min(raw, 2 * per_step * (episode.length + 1)) if per_step else raw) + (1 << 20)  # + metadata
        try:
            free = shutil.disk_usage(self.path.parent).free
            self._size_before = self.path.stat().st_size
        except OSError:
            return
        if free < need:
            raise OSError(
                errno.ENOSPC,
                f"No space left on device: episode {self._episodes} needs up to {need / 2**20:.1f} MB, "
                f"{free / 2**20:.1f} MB are free",
                str(self.path),
            )

    def close(self, complete: bool = True) -> None:
        """Close the file, marking it complete only when every write succeeded, the caller finished
        (`complete=False`: it stopped early) and everything before the mark is on disk."""
        if not self._file.id.valid:
            return
        try:
            if complete and not self._failed:
                self._file.flush()
                self._file.attrs["complete"] = True
        finally:
            try:
                self._file.close()
            except (OSError, RuntimeError):
                if complete and not self._failed:
                    raise  # otherwise the caller's own error (a full disk, an interrupt) is the one to tell

    def __enter__(self) -> HDF5Writer:
        return self

    def __exit__(self, exc_type, *exc) -> None:
        self.close(complete=exc_type is None)


class HDF5Reader:
    """Reads a dcwm HDF5 dataset; corrupt, truncated or foreign files raise a one-line DcwmError.

    A damaged file (see the module's doc) is refused unless `allow_damaged`, which `validate` uses to list
    what is damaged (`damaged`) next to the finished episodes it can still read.
    """

    def __init__(self, path: Path, allow_damaged: bool = False) -> None:
        self.path = schema.regular_file(Path(path), "an HDF5 dataset")
        with open(self.path, "rb") as fh:
            if fh.read(8) != HDF5_MAGIC:
                raise DcwmError(f"{self.path} is not an HDF5 file")
        try:
            self._file = h5py.File(self.path, "r")
        except (OSError, RuntimeError, ValueError) as exc:
            raise DcwmError(f"{self.path} is a corrupt or truncated HDF5 file ({_short(exc)})") from None
        try:
            self._read_root()
        except DcwmError:
            self._file.close()
            raise
        except (OSError, RuntimeError, KeyError, ValueError, TypeError) as exc:  # h5py on a damaged root
            self._file.close()
            raise DcwmError(f"{self.path} is a corrupt HDF5 file ({_short(exc)})") from None
        if self.damaged and not allow_damaged:
            self._file.close()
            more = f" (and {len(self.damaged) - 1} more)" if len(self.damaged) > 1 else ""
            raise DamagedDataError(self.path, self.damaged[0] + more)

    def _read_root(self) -> None:
        """The root attributes (metadata, config, complete), each checked against the schema, and the groups."""
        attrs = self._file.attrs
        if "metadata" not in attrs:
            raise DcwmError(f"{self.path} is HDF5 but not a dcwm dataset (no 'metadata' attribute)")
        where = str(self.path)
        self.metadata = DatasetMetadata.from_json(
            schema.text(attrs["metadata"], f"{where}: the metadata attribute"), where=where
        )
        self.config_text = schema.text(attrs.get("config", ""), f"{where}: the config attribute")
        self.complete = schema.boolean(attrs.get("complete", False), f"{where}: the complete attribute")
        self._names: list[str] = []
        self.incomplete_groups: list[str] = []  # the one a writer was busy with when it stopped
        self.damaged: list[str] = []  # what no longer reads back as written, as sentences
        self.undigested: list[str] = []  # finished episodes from before digests: their arrays cannot be checked
        self._sort_groups()

    def _sort_groups(self) -> None:
        """Finished, unfinished or damaged: a group the recorded count covers was finished, so if it cannot
        be read now it was damaged after writing; past the count it is the one the writer was busy with."""
        try:
            recorded = schema.integer(
                self._file.attrs.get("total_episodes", 0), "total_episodes", 0, schema.LIMITS["episodes"]
            )
        except DcwmError:
            recorded = 0
            self.damaged.append("its total_episodes attribute is not a count")
        numbers = {name: _episode_number(name) for name in self._file.keys() if name.startswith("episode_")}
        for name in sorted(numbers, key=numbers.get):
            try:
                problem = self._group_problem(name)
            except _LinkFound as exc:
                self.damaged.append(str(exc))
                continue
            if problem is None:
                self._names.append(name)
            elif 0 <= numbers[name] < recorded:
                self.damaged.append(f"{name} {problem}, though the file records {recorded} finished episodes")
            else:
                self.incomplete_groups.append(name)
        present = {n for n in numbers.values() if 0 <= n < recorded}
        if len(present) < recorded:
            first = next(i for i in range(recorded) if i not in present)
            more = f" (and {recorded - len(present) - 1} more)" if recorded - len(present) > 1 else ""
            self.damaged.append(
                f"episode_{first} is missing{more}, though the file records {recorded} finished episodes"
            )

    def _group_problem(self, name: str) -> str | None:
        """Why the group `name` is not a finished episode, or None when it is."""
        try:
            group = _member(self._file, name)
            if not isinstance(group, h5py.Group):
                return "is not a group"
            if not bool(group.attrs.get("complete", False)):
                return "is not marked finished"
            if "sha256" not in group.attrs:
                self.undigested.append(name)
        except (OSError, KeyError, RuntimeError, ValueError) as exc:
            return f"cannot be read ({_short(exc)})"
        return None

    def __len__(self) -> int:
        return len(self._names)

    def frame_shapes(self, index: int) -> dict[str, tuple[int, ...]]:
        """camera → [T+1, H, W, 3] of episode `index`'s frames as their datasets declare them: nothing is read."""
        name = self._names[index]
        where = f"{self.path} {name}"
        with self._reading(name):
            group = _member(self._file, name)
            try:
                return {cam: tuple(dataset.shape) for cam, dataset in self._image_datasets(group, where).items()}
            except DcwmError as exc:
                if "sha256" in group.attrs:  # finished and written as the schema says, as in `episode`
                    raise DamagedDataError(self.path, str(exc).removeprefix(f"{self.path} ")) from None
                raise

    @contextlib.contextmanager
    def _reading(self, name: str) -> Iterator[None]:
        """Reading episode `name`: a link out of the file or an h5py failure is damage, a DcwmError stays what it is."""
        try:
            yield
        except _LinkFound as exc:
            raise DamagedDataError(self.path, str(exc)) from None
        except DcwmError:
            raise
        except (OSError, KeyError, RuntimeError, ValueError, TypeError) as exc:
            raise DamagedDataError(self.path, f"{name} cannot be read ({_short(exc)})") from None

    def _image_datasets(self, group: h5py.Group, where: str) -> dict[str, h5py.Dataset]:
        """The episode's image datasets, each of the rank, dtype and a declared size the file and memory hold."""
        if group.get("images", getlink=True) is None:
            return {}
        images = _member(group, "images")
        if not isinstance(images, h5py.Group):
            raise DcwmError(f"{where}: images must be a group of one dataset per camera, not a dataset")
        out = {}
        for cam in images.keys():
            obj = _member(images, cam)
            if not isinstance(obj, h5py.Dataset):
                raise DcwmError(f"{where}: images/{cam} must be a dataset, not a group")
            schema.check_array(
                f"images/{cam}",
                obj.shape or (),
                obj.dtype,
                schema.IMAGES,
                where,
                stored_bytes=obj.id.get_storage_size(),
            )
            out[cam] = obj
        return out

    def episode(self, index: int, images: bool = True) -> Episode:
        """Episode `index`, checked against the schema before it is read and against the digests written with it
        after; a damaged one raises DamagedDataError. Its frames are read only with `images`, and only when their
        declared size is the metadata's (without them, their digests are not checked either)."""
        name = self._names[index]
        where = f"{self.path} {name}"
        with self._reading(name):
            group = _member(self._file, name)
            digested = "sha256" in group.attrs
            try:  # what is read is first checked: datasets of the rank, dtype and a size the file holds
                arrays = {path: self._read(group, path, spec, where) for path, spec in _SPECS.items()}
                frames = self._image_datasets(group, where)
                info = schema.text(group.attrs.get("info", "{}"), f"{where}: the info attribute")
                if "length" in group.attrs:  # the writer records T: the actions hold T rows
                    length = schema.integer(group.attrs["length"], f"{where}: the length attribute", 0)
                    if length != len(arrays["actions"]):
                        raise DcwmError(
                            f"{where}: the length attribute says {length} steps, the actions hold "
                            f"{len(arrays['actions'])}"
                        )
            except DcwmError as exc:
                if digested:  # it was finished, and written as the schema says: so it was changed since
                    raise DamagedDataError(self.path, str(exc).removeprefix(f"{self.path} ")) from None
                raise
            if images:  # a frame of another size than the metadata's is not data to read (nor damage: writers allow it)
                refused = self.metadata.frame_problems({cam: tuple(d.shape) for cam, d in frames.items()})
                if refused:
                    raise DcwmError(f"{where}: {refused[0]}; refused before reading")
                arrays |= {f"images/{cam}": dataset[()] for cam, dataset in frames.items()}
            written = json.loads(schema.text(group.attrs["sha256"], "sha256")) if digested else None
            if not isinstance(written, dict | None):
                raise ValueError("its sha256 attribute is not a mapping")
        if written is not None:
            actual = _digests(arrays, info)
            if not images:  # frames not read: their digests cannot be compared
                written = {k: v for k, v in written.items() if not str(k).startswith("images/")}
            changed = sorted(k for k in written.keys() | actual.keys() if written.get(k) != actual.get(k))
            if changed:
                raise DamagedDataError(
                    self.path,
                    f"{name}: the sha256 of {', '.join(changed)} differs from the one recorded when it was written",
                )
        info_dict = schema.json_object(info, f"{where}: the info attribute")
        images = {path.removeprefix("images/"): a for path, a in arrays.items() if path.startswith("images/")}
        return episode_from_arrays({field: arrays[path] for path, field in _STEP_DATASETS.items()}, images, info_dict)

    @staticmethod
    def _read(group: h5py.Group, path: str, spec: schema.ArraySpec, where: str, label: str | None = None) -> np.ndarray:
        """One dataset, read only once its rank, dtype and declared size pass the schema."""
        obj = _member(group, path)
        label = label or path
        if not isinstance(obj, h5py.Dataset):
            raise DcwmError(f"{where}: {label} must be a dataset, not a group")
        # what the file holds for it: unallocated chunks (or contiguous space) would read as fill values, any size
        schema.check_array(label, obj.shape or (), obj.dtype, spec, where, stored_bytes=obj.id.get_storage_size())
        return obj[()]

    def __iter__(self) -> Iterator[Episode]:
        for i in range(len(self)):
            yield self.episode(i)

    def close(self) -> None:
        self._file.close()

    def __enter__(self) -> HDF5Reader:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


class _LinkFound(Exception):
    """A soft or external link where dcwm writes only groups and datasets."""


def _member(group: h5py.Group, path: str) -> h5py.Group | h5py.Dataset:
    """group[path] through hard links only: dcwm never writes links, and a soft or external one would
    read another object or another file (an external link reaches anywhere on disk)."""
    obj = group
    for part in path.split("/"):
        if not isinstance(obj, h5py.Group):
            raise DcwmError(f"{obj.name.lstrip('/')} must be a group, not a dataset (reading {path})")
        link = obj.get(part, getlink=True)
        if isinstance(link, h5py.ExternalLink | h5py.SoftLink):
            where = f"{obj.name.rstrip('/')}/{part}".lstrip("/")
            target = f"{link.filename}:{link.path}" if isinstance(link, h5py.ExternalLink) else link.path
            kind = "an external" if isinstance(link, h5py.ExternalLink) else "a soft"
            raise _LinkFound(f"{where} is {kind} link to {target} (dcwm files hold no links; it is not followed)")
        obj = obj[part]
    return obj


def _short(exc: BaseException) -> str:
    """h5py's message without its quotes (KeyError) and details after ';'."""
    return short(exc).split(";")[0]


def _episode_number(name: str) -> int:
    try:
        return int(name.split("_", 1)[1])
    except ValueError:
        return -1
