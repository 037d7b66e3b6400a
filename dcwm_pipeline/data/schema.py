"""What every reader checks before it uses what it read: one schema per format, the writers' own layout.

A reader hands what it found (a JSON value, an attribute, a dataset's declared shape and dtype, a checkpoint's
state) to the checks here before it allocates or computes anything from it. A value of the wrong type, a
shape the writer never writes, or a declared size that the file does not hold or that memory cannot, is one
line naming the file and the field (`DcwmError`), never an exception from deep inside numpy, h5py or torch.

What is checked here makes a file unreadable. What is readable but wrong (a row count that disagrees with the
episode length, NaN values, an action outside [-1, 1]) is left to `Episode.problems`, which `validate`
reports as problems of the data (exit 1).
"""

from __future__ import annotations

import math
import os
import re
import stat
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from dcwm_pipeline.errors import DcwmError

# Bounds far above any real dataset, far below what would exhaust memory: a declared size past them is hostile.
LIMITS = {
    "obs_dim": 100_000,
    "act_dim": 10_000,
    "action_repeat": 1_000,
    "max_episode_steps": 10_000_000,
    "image_side": 4_096,
    "cameras": 64,
    "episodes": 10_000_000,
    "control_freq": 100_000.0,
}
NAME = re.compile(r"^[A-Za-z0-9_.+-]{1,128}$")  # a camera name: a plain name (it becomes a path part and a topic)


def describe(value: Any) -> str:
    """A value for an error message: its repr, short."""
    text = repr(value)
    return text if len(text) <= 40 else text[:39] + "…"


# ------------------------------------------------------------------------------------------------ scalars


def integer(value: Any, what: str, lo: int | None = None, hi: int | None = None) -> int:
    """An int (not a bool, not a float, not a string) in [lo, hi]."""
    if isinstance(value, bool) or not isinstance(value, int):
        if hasattr(value, "dtype") and getattr(value, "shape", None) == () and value.dtype.kind in "iu":
            value = int(value)  # a numpy scalar read from a file
        else:
            raise DcwmError(f"{what} must be an integer, got {describe(value)}")
    if (lo is not None and value < lo) or (hi is not None and value > hi):
        raise DcwmError(
            f"{what} must be in [{lo if lo is not None else '-∞'}, {hi if hi is not None else '∞'}], got {value}"
        )
    return value


def number(value: Any, what: str, lo: float | None = None, hi: float | None = None, lo_open: bool = False) -> float:
    """A finite real number (an int is fine) in [lo, hi] ((lo, hi] with `lo_open`)."""
    if isinstance(value, bool) or not isinstance(value, int | float):
        if hasattr(value, "dtype") and getattr(value, "shape", None) == () and value.dtype.kind in "iuf":
            value = value.item()
        else:
            raise DcwmError(f"{what} must be a number, got {describe(value)}")
    if not math.isfinite(value):
        raise DcwmError(f"{what} must be a finite number, got {value}")
    if (lo is not None and (value < lo or (lo_open and value == lo))) or (hi is not None and value > hi):
        left = "(" if lo_open else "["
        raise DcwmError(
            f"{what} must be in {left}{lo if lo is not None else '-∞'}, {hi if hi is not None else '∞'}], got {value:g}"
        )
    return float(value)


def text(value: Any, what: str) -> str:
    """A string; bytes must be UTF-8 (HDF5 attributes come back as bytes, numpy strings or opaque blobs)."""
    if (
        hasattr(value, "tobytes")
        and getattr(value, "dtype", None) is not None
        and value.dtype.kind in "SVO"
        and value.shape == ()
    ):
        value = value.item() if value.dtype.kind != "V" else value.tobytes()
    if isinstance(value, bytes):
        try:
            return value.decode("utf-8")
        except UnicodeDecodeError:
            raise DcwmError(f"{what} is not UTF-8 text") from None
    if isinstance(value, str):
        try:
            value.encode("utf-8")
        except UnicodeEncodeError:
            raise DcwmError(f"{what} is not UTF-8 text") from None
        return value
    raise DcwmError(f"{what} must be text, got {type(value).__name__}")


def boolean(value: Any, what: str) -> bool:
    if isinstance(value, bool):
        return value
    if hasattr(value, "dtype") and getattr(value, "shape", None) == () and value.dtype.kind in "biu":
        return bool(value)
    raise DcwmError(f"{what} must be true or false, got {describe(value)}")


def mapping(value: Any, what: str) -> dict:
    if not isinstance(value, dict):
        raise DcwmError(f"{what} must be a JSON object (a mapping), got {type(value).__name__}")
    return value


def json_object(raw: Any, what: str) -> dict:
    """Text holding a JSON object (an episode's info, a metadata record)."""
    import json

    try:
        data = json.loads(text(raw, what))
    except ValueError:
        raise DcwmError(f"{what} is not valid JSON") from None
    return mapping(data, what)


# ------------------------------------------------------------------------------------------------ metadata


def metadata_fields(data: Any, where: str) -> dict[str, Any]:
    """The DatasetMetadata fields of a JSON record, each of the type and in the range the writer gives it."""
    data = mapping(data, f"{where}: dataset metadata")

    def what(key: str) -> str:
        return f"{where}: metadata {key}"

    out = dict(data)
    for key in ("env_id", "suite", "task"):
        if key in data:
            out[key] = text(data[key], what(key))
    for key in ("dcwm_version", "schema_version"):
        if key in data:
            out[key] = text(data[key], what(key))
    if "obs_dim" in data:
        out["obs_dim"] = integer(data["obs_dim"], what("obs_dim"), 1, LIMITS["obs_dim"])
    if "act_dim" in data:
        out["act_dim"] = integer(data["act_dim"], what("act_dim"), 1, LIMITS["act_dim"])
    if "action_repeat" in data:
        out["action_repeat"] = integer(data["action_repeat"], what("action_repeat"), 1, LIMITS["action_repeat"])
    if "max_episode_steps" in data:
        out["max_episode_steps"] = integer(
            data["max_episode_steps"], what("max_episode_steps"), 1, LIMITS["max_episode_steps"]
        )
    if "control_freq" in data:
        out["control_freq"] = number(
            data["control_freq"], what("control_freq"), 0, LIMITS["control_freq"], lo_open=True
        )
    if "has_success" in data:
        out["has_success"] = boolean(data["has_success"], what("has_success"))
    cameras = data.get("cameras") or []
    if not isinstance(cameras, list | tuple) or len(cameras) > LIMITS["cameras"]:
        raise DcwmError(
            f"{what('cameras')} must be a list of at most {LIMITS['cameras']} names, got {describe(cameras)}"
        )
    for cam in cameras:
        if not isinstance(cam, str) or not NAME.match(cam):
            raise DcwmError(f"{what('cameras')} must hold plain names (letters, digits, _ . + -), got {describe(cam)}")
    out["cameras"] = tuple(cameras)
    size = data.get("image_size")
    if size is not None and size != []:
        if not isinstance(size, list | tuple) or len(size) != 2:
            raise DcwmError(f"{what('image_size')} must be [height, width], got {describe(size)}")
        out["image_size"] = tuple(integer(v, what("image_size"), 1, LIMITS["image_side"]) for v in size)
    else:
        out["image_size"] = None
    if cameras and out["image_size"] is None:
        raise DcwmError(f"{what('image_size')} is missing, though the dataset records cameras {list(cameras)}")
    for key in ("policy", "env_config"):
        if key in data and data[key] is not None:
            out[key] = mapping(data[key], what(key))
        elif key in data:
            out[key] = {}
    if data.get("seed") is not None:
        out["seed"] = integer(data["seed"], what("seed"))
    return out


# ------------------------------------------------------------------------------------------------ arrays


@dataclass(frozen=True)
class ArraySpec:
    """What the writer writes for one per-episode array: its rank and the dtype kinds a reader accepts."""

    ndim: int
    kinds: str  # numpy dtype kinds: b bool, i/u integers, f floats


EPISODE_ARRAYS = {
    "observations": ArraySpec(2, "fiub"),
    "actions": ArraySpec(2, "fiub"),
    "rewards": ArraySpec(1, "fiub"),
    "terminations": ArraySpec(1, "biu"),
    "truncations": ArraySpec(1, "biu"),
    "success": ArraySpec(1, "biu"),
}
IMAGES = ArraySpec(4, "u")


def memory_budget() -> int:
    """Bytes one array may take: half the memory available now (MemAvailable), at most 64 GiB."""
    try:
        for line in Path("/proc/meminfo").read_text().splitlines():
            if line.startswith("MemAvailable:"):
                return min(int(line.split()[1]) * 1024 // 2, 64 << 30)
    except (OSError, ValueError, IndexError):
        pass
    return 8 << 30


def check_array(
    name: str,
    shape: tuple[int, ...],
    dtype: Any,
    spec: ArraySpec,
    where: str,
    stored_bytes: int | None = None,
    max_ratio: int = 1100,
) -> None:
    """Refuse an array a reader should not load: wrong rank or dtype, or a declared size that the file does
    not hold (`stored_bytes` × `max_ratio`, gzip's best ratio is ≈ 1030:1) or that memory cannot."""
    import numpy as np

    dtype = np.dtype(dtype)
    if dtype.kind not in spec.kinds or dtype.fields is not None:
        raise DcwmError(
            f"{where}: {name} must be numeric ({'uint8' if spec is IMAGES else 'float, int or bool'}), got dtype "
            f"{dtype}"
        )
    if len(shape) != spec.ndim:
        expect = {1: "[T]", 2: "[rows, size]", 4: "[T+1, H, W, 3]"}[spec.ndim]
        raise DcwmError(f"{where}: {name} must be {spec.ndim}-D {expect}, got shape {tuple(shape)}")
    if spec is IMAGES and shape[-1] != 3:
        raise DcwmError(f"{where}: {name} must be RGB frames [T+1, H, W, 3], got shape {tuple(shape)}")
    nbytes = math.prod(shape) * dtype.itemsize
    if stored_bytes is not None and nbytes > max_ratio * stored_bytes + (1 << 20):
        raise DcwmError(
            f"{where}: {name} declares shape {tuple(shape)} ({nbytes / 2**30:.1f} GiB) but the file holds only "
            f"{stored_bytes} bytes of it"
        )
    budget = memory_budget()
    if nbytes > budget:
        raise DcwmError(
            f"{where}: {name} declares shape {tuple(shape)} ({nbytes / 2**30:.1f} GiB), more than the "
            f"{budget / 2**30:.1f} GiB of memory available"
        )


def equal_lengths(vectors: list, name: str, where: str) -> int | None:
    """The common length of a stream of vectors (MCAP messages), None when there are none."""
    sizes = {len(v) for v in vectors}
    if len(sizes) > 1:
        raise DcwmError(
            f"{where}: {name} vectors have different sizes ({', '.join(map(str, sorted(sizes)[:4]))}): they are not "
            "one array"
        )
    return sizes.pop() if sizes else None


# ------------------------------------------------------------------------------------------------ encoded images

PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
_JPEG_SOF = {0xC0, 0xC1, 0xC2, 0xC3, 0xC5, 0xC6, 0xC7, 0xC9, 0xCA, 0xCB, 0xCD, 0xCE, 0xCF}  # SOFn, not DHT/JPG/DAC


def encoded_image_size(data: bytes, what: str) -> tuple[int, int]:
    """(height, width) of a PNG or JPEG from its header, so a frame's size is known before any pixel is decoded:
    a few kilobytes of PNG can hold a 3000×3000 frame (27 MB decoded), a decompression bomb."""
    if data[:8] == PNG_SIGNATURE:
        if len(data) < 24 or data[12:16] != b"IHDR":
            raise DcwmError(f"{what} is a PNG without an IHDR header")
        width, height = int.from_bytes(data[16:20], "big"), int.from_bytes(data[20:24], "big")
        return height, width
    if data[:2] == b"\xff\xd8":
        at = 2
        while at + 4 <= len(data):
            if data[at] != 0xFF:
                break
            marker = data[at + 1]
            if marker == 0xFF:  # fill byte before a marker
                at += 1
                continue
            if marker in (0x01, *range(0xD0, 0xD8)):  # markers without a length
                at += 2
                continue
            length = int.from_bytes(data[at + 2 : at + 4], "big")
            if marker in _JPEG_SOF:
                if length < 7 or at + 9 > len(data):
                    break
                return int.from_bytes(data[at + 5 : at + 7], "big"), int.from_bytes(data[at + 7 : at + 9], "big")
            if marker == 0xDA or length < 2:  # scan data before any frame header
                break
            at += 2 + length
        raise DcwmError(f"{what} is a JPEG without a readable frame header (SOF)")
    raise DcwmError(f"{what} is neither PNG nor JPEG")


def encoded_frames_shape(frames: list[bytes], what: str) -> tuple[int, int, int, int]:
    """[n, H, W, 3]: the array a camera's encoded frames decode to (as RGB), read from their headers only."""
    sizes = {encoded_image_size(data, f"{what} frame {k}") for k, data in enumerate(frames)}
    if len(sizes) > 1:
        listed = ", ".join(f"{h}×{w}" for h, w in sorted(sizes)[:4])
        raise DcwmError(f"{what} frames have different sizes ({listed}): they are not one array")
    height, width = sizes.pop() if sizes else (0, 0)
    return len(frames), height, width, 3


# ------------------------------------------------------------------------------------------------ files


def regular_file(path: Path, what: str = "") -> Path:
    """`path` is a regular file (a FIFO, device or socket would block or never end when read)."""
    try:
        mode = os.stat(path).st_mode
    except FileNotFoundError:
        raise DcwmError(f"{what or 'file'} not found: {path}") from None
    except OSError as exc:
        raise DcwmError(f"cannot read {path}: {exc.strerror}") from None
    if not stat.S_ISREG(mode):
        kind = (
            "a FIFO (named pipe)"
            if stat.S_ISFIFO(mode)
            else "a device"
            if stat.S_ISCHR(mode) or stat.S_ISBLK(mode)
            else "a socket"
            if stat.S_ISSOCK(mode)
            else "a folder"
            if stat.S_ISDIR(mode)
            else "not a regular file"
        )
        raise DcwmError(f"{path} is {kind}, not a regular file{' (' + what + ')' if what else ''}")
    return Path(path)


def read_text(path: Path, what: str) -> str:
    """The UTF-8 text of a small regular file."""
    regular_file(path, what)
    try:
        return path.read_bytes().decode("utf-8")
    except UnicodeDecodeError:
        raise DcwmError(f"{path} ({what}) is not UTF-8 text") from None
    except OSError as exc:
        raise DcwmError(f"cannot read {path}: {exc.strerror}") from None


# ------------------------------------------------------------------------------------------------ LeRobot

REPO_ID = re.compile(r"^[A-Za-z0-9_.-]{1,96}/[A-Za-z0-9_.-]{1,96}$")


def lerobot_record(record: Any, where: str) -> dict[str, Any]:
    """meta/dcwm.json: the metadata, config text, repo id and per-episode infos dcwm writes next to LeRobot's."""
    record = mapping(record, f"{where}: meta/dcwm.json")
    if "metadata" not in record:
        raise DcwmError(f"{where}: meta/dcwm.json lacks metadata")
    episodes = record.get("episodes", [])
    if not isinstance(episodes, list) or not all(isinstance(e, dict) for e in episodes):
        raise DcwmError(f"{where}: meta/dcwm.json episodes must be a list of objects, got {describe(episodes)}")
    config = record.get("config", "")
    if not isinstance(config, str):
        raise DcwmError(f"{where}: meta/dcwm.json config must be text, got {type(config).__name__}")
    repo_id = record.get("repo_id")
    if repo_id is not None and (not isinstance(repo_id, str) or ".." in repo_id or not REPO_ID.match(repo_id)):
        raise DcwmError(f"{where}: meta/dcwm.json repo_id must be USER/NAME, got {describe(repo_id)}")
    return record


def lerobot_info(info: Any, where: str, metadata: Any, features: dict[str, dict]) -> None:
    """meta/info.json: every feature dcwm reads is declared, with the dtype and shape dcwm writes."""
    info = mapping(info, f"{where}: meta/info.json")
    declared = info.get("features")
    if not isinstance(declared, dict):
        raise DcwmError(f"{where}: meta/info.json features must be a mapping, got {describe(declared)}")
    for name, spec in features.items():
        got = declared.get(name)
        if not isinstance(got, dict):
            raise DcwmError(f"{where}: meta/info.json declares no feature {name!r}, which the dataset metadata needs")
        if got.get("dtype") != spec["dtype"] or list(got.get("shape") or []) != list(spec["shape"]):
            raise DcwmError(
                f"{where}: feature {name!r} is {got.get('dtype')} {got.get('shape')}, expected {spec['dtype']} "
                f"{list(spec['shape'])}"
            )
    for key in ("total_episodes", "total_frames"):
        if key in info:
            integer(info[key], f"{where}: meta/info.json {key}", 0, LIMITS["episodes"] * 1000)
    if "fps" in info:
        number(info["fps"], f"{where}: meta/info.json fps", 0, LIMITS["control_freq"], lo_open=True)


# ------------------------------------------------------------------------------------------------ checkpoints


def replay_arrays(arrays: dict[str, Any], obs_dim: int, act_dim: int, where: str) -> None:
    """replay.safetensors: the online buffer, episodes of `lengths` transitions laid end to end."""
    import numpy as np

    missing = sorted({"obs", "act", "rew", "term", "lengths"} - set(arrays))
    if missing:
        raise DcwmError(f"{where}: replay.safetensors lacks {', '.join(missing)}")
    lengths = arrays["lengths"]
    if lengths.ndim != 1 or lengths.dtype.kind not in "iu" or (lengths < 1).any():
        raise DcwmError(f"{where}: replay.safetensors lengths must be positive episode lengths")
    steps = int(lengths.sum())
    expect = {"obs": (steps + len(lengths), obs_dim), "act": (steps, act_dim), "rew": (steps,), "term": (steps,)}
    for key, shape in expect.items():
        if tuple(arrays[key].shape) != shape:
            raise DcwmError(f"{where}: replay.safetensors {key} has shape {tuple(arrays[key].shape)}, expected {shape}")
    for key in ("obs", "act", "rew"):
        if arrays[key].dtype.kind != "f" or not np.isfinite(arrays[key]).all():
            raise DcwmError(f"{where}: replay.safetensors {key} holds non-finite or non-float values")
