"""Convert a dataset between HDF5, MCAP, LeRobot v3 and Minari: episode by episode through the canonical Episode.

Lossless for every field both formats hold (all four hold all of them): arrays keep their dtype and
bits, images their pixels, and the dataset metadata, resolved config and per-episode info carry over.
The output is built under a temporary name and renamed into place when complete, so a failed or
interrupted conversion never leaves a half-written dataset under the requested name, and an existing
output is replaced (with --overwrite) only once the new one is whole.
"""

from __future__ import annotations

import shutil
import time
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path

from dcwm_pipeline import claims
from dcwm_pipeline.data import FORMATS, DatasetMetadata, DatasetReader, Episode, create_writer, open_dataset
from dcwm_pipeline.data.files import check_output, replace_path
from dcwm_pipeline.errors import DcwmError


@dataclass
class ConvertResult:
    path: Path
    format: str
    episodes: int
    steps: int
    seconds: float


def format_for_path(path: Path) -> str | None:
    """The format a path's suffix names (.hdf5/.h5, .mcap, .lerobot), or None."""
    return {".hdf5": "hdf5", ".h5": "hdf5", ".mcap": "mcap", ".lerobot": "lerobot"}.get(Path(path).suffix.lower())


def write_dataset(
    episodes: Iterable[Episode],
    fmt: str,
    out: Path,
    metadata: DatasetMetadata,
    config_text: str = "",
    overwrite: bool = False,
    on_episode: Callable[[int, Episode], None] | None = None,
) -> ConvertResult:
    """Write `episodes` (an iterable of Episode) as a new `fmt` dataset at `out`, atomically; `out` is claimed
    (claims.py) meanwhile, so a second writer of it is refused rather than sharing its temporary files."""
    if fmt not in FORMATS:
        raise DcwmError(f"unknown format {fmt!r}; choose from {', '.join(FORMATS)}")
    out = Path(out)
    with claims.claim(claims.file_claim(out), "datasets", what=str(out)):
        return _write_dataset(episodes, fmt, out, metadata, config_text, overwrite, on_episode)


def _write_dataset(
    episodes: Iterable[Episode],
    fmt: str,
    out: Path,
    metadata: DatasetMetadata,
    config_text: str,
    overwrite: bool,
    on_episode: Callable[[int, Episode], None] | None,
) -> ConvertResult:
    check_output(out, overwrite)
    start = time.perf_counter()
    tmp = out.with_name(f".{out.name}.partial")
    staged = fmt in ("lerobot", "minari")  # these writers build in their own .partial folder and rename
    target = out if staged else tmp
    n = steps = 0
    try:
        with create_writer(fmt, target, metadata, config_text, overwrite=overwrite if staged else True) as writer:
            for episode in episodes:
                writer.write(episode)
                n += 1
                steps += episode.length
                if on_episode is not None:
                    on_episode(n - 1, episode)
    except BaseException:
        for leftover in (tmp, out.with_name(out.name + ".partial")):
            if leftover.is_dir():
                shutil.rmtree(leftover, ignore_errors=True)
            elif leftover.exists():
                leftover.unlink()
        raise
    if target == tmp:
        replace_path(tmp, out, overwrite)
    return ConvertResult(out, fmt, n, steps, time.perf_counter() - start)


def checked_episodes(reader: DatasetReader, name: str) -> Iterator[Episode]:
    """The reader's episodes, each refused in one line when `validate` would report it, so that a conversion does
    not pass invalid data on as a new, clean-looking file."""
    md = reader.metadata
    for i in range(len(reader)):
        episode = reader.episode(i)
        problems = md.episode_problems(episode)
        if problems:
            more = f" (+{len(problems) - 1} more)" if len(problems) > 1 else ""
            raise DcwmError(
                f"{name}: episode {i}: {problems[0]}{more}; `dcwm datasets validate` lists every problem, --force "
                "passes it on anyway"
            )
        yield episode


def convert_dataset(
    src: str | Path,
    fmt: str,
    out: Path,
    overwrite: bool = False,
    on_episode: Callable[[int, Episode], None] | None = None,
    force: bool = False,
) -> ConvertResult:
    """Read every episode of `src` (any format, or hf://USER/NAME) and write them as `fmt` at `out`; an episode
    with problems stops it (no output is left) unless `force`."""
    fmt = fmt.lower()
    if fmt not in FORMATS:
        raise DcwmError(f"unknown format {fmt!r}; choose from {', '.join(FORMATS)}")
    out = Path(out)
    check_output(out, overwrite, [Path(str(src))])
    with open_dataset(src) as reader:
        if len(reader) == 0:
            raise DcwmError(f"{src} holds no episodes; nothing to convert")
        if out.exists() and out.resolve() == Path(reader.path).resolve():
            raise DcwmError(f"--out {out} is the source dataset; write to another path")
        episodes = iter(reader) if force else checked_episodes(reader, str(src))
        return write_dataset(episodes, fmt, out, reader.metadata, reader.config_text, overwrite, on_episode)
