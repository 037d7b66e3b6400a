"""LeRobot v3.0 datasets, written and read through the `lerobot` package itself.

Layout (a folder; what `LeRobotDataset.create / add_frame / save_episode / finalize` produce):
    meta/info.json, meta/stats.json, meta/tasks.parquet, meta/episodes/…   LeRobot's own metadata
    data/chunk-000/file-000.parquet                                        one row per frame
    meta/dcwm.json     dcwm's DatasetMetadata, resolved config and per-episode info (seed, policy, noise)

Frames: an episode of T steps is T+1 frames. Frame t < T holds `observation.state` s_t,
`observation.images.<cam>` at t, `action` a_t and what that action led to: `next.reward`, `next.done`
(terminated or truncated), `next.truncated`, `next.success`. The extra last frame holds the final
observation s_T (kept, as every dcwm format keeps it) with `final_observation` = True, a zero action and
zero/False `next.*`; drop it to get LeRobot's usual one-frame-per-action view.

Images are LeRobot `image` features (PNG inside the parquet), not `video` features: LeRobot's video path
is lossy (AV1 in yuv420p), and dcwm's formats must convert into each other without changing a pixel.

Crash safety: LeRobot writes parquet footers only at `finalize()`, so the writer builds the dataset in
`<path>.partial` and renames it to `<path>` when it closes; a killed writer leaves only the `.partial`
folder, and every finished episode is still in the HDF5/MCAP files written next to it.
"""

from __future__ import annotations

import contextlib
import io
import json
import logging
import shutil
import warnings
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import numpy as np

from dcwm_pipeline.data import schema
from dcwm_pipeline.data.episode import DatasetMetadata, Episode, episode_from_arrays
from dcwm_pipeline.data.files import prepare_output, replace_path
from dcwm_pipeline.errors import DcwmError, short
from dcwm_pipeline.run_folder import already_exists

CODEBASE_VERSION = "v3.0"
DCWM_META = "meta/dcwm.json"
INFO = "meta/info.json"
STATE, ACTION, REWARD, DONE, TRUNCATED, SUCCESS, FINAL = (
    "observation.state",
    "action",
    "next.reward",
    "next.done",
    "next.truncated",
    "next.success",
    "final_observation",
)
IMAGE_PREFIX = "observation.images."


def is_lerobot_folder(path: Path) -> bool:
    """A folder that looks like a LeRobot dataset (has meta/ or data/), whether or not it is intact."""
    return path.is_dir() and ((path / "meta").is_dir() or (path / "data").is_dir())


def lerobot_features(metadata: DatasetMetadata) -> dict[str, dict]:
    """The LeRobot feature spec of a dcwm dataset: dtype, shape and names of every per-frame column."""

    def scalar(dtype: str) -> dict:
        return {"dtype": dtype, "shape": (1,), "names": None}

    features = {
        STATE: {"dtype": "float32", "shape": (metadata.obs_dim,), "names": None},
        ACTION: {"dtype": "float32", "shape": (metadata.act_dim,), "names": None},
        REWARD: scalar("float32"),
        DONE: scalar("bool"),
        TRUNCATED: scalar("bool"),
        SUCCESS: scalar("bool"),
        FINAL: scalar("bool"),
    }
    if metadata.cameras:
        h, w = metadata.image_size or (0, 0)
        for cam in metadata.cameras:
            features[IMAGE_PREFIX + cam] = {
                "dtype": "image",
                "shape": (h, w, 3),
                "names": ["height", "width", "channels"],
            }
    return features


@contextmanager
def _quiet():
    """LeRobot and `datasets` print progress bars and dtype warnings per episode; dcwm has its own progress."""
    import datasets

    was_enabled = datasets.is_progress_bar_enabled()
    datasets.disable_progress_bars()
    level = logging.getLogger().level
    logging.getLogger().setLevel(max(level, logging.WARNING))
    library = logging.getLogger("datasets")  # it logs a failed parquet read as ERROR: dcwm reports it, in one line
    library_level = library.level
    library.setLevel(logging.CRITICAL + 1)
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            yield
    finally:
        library.setLevel(library_level)
        logging.getLogger().setLevel(level)
        if was_enabled:
            datasets.enable_progress_bars()


class LeRobotWriter:
    """Appends episodes to a new LeRobot v3.0 dataset folder; `close()` finalizes it and moves it into place."""

    extension = ".lerobot"

    def __init__(
        self,
        path: Path,
        metadata: DatasetMetadata,
        config_text: str = "",
        overwrite: bool = False,
        repo_id: str | None = None,
    ) -> None:
        self.path = Path(path)
        if (self.path.exists() or self.path.is_symlink()) and not overwrite:
            raise already_exists(self.path)
        self.metadata = metadata
        self._config_text = config_text
        self._overwrite = overwrite
        self._infos: list[dict] = []
        self._partial = prepare_output(self.path.with_name(self.path.name + ".partial"), overwrite=True)
        self.repo_id = repo_id or f"local/{self.path.name.removesuffix(self.extension) or 'dataset'}"
        fps = int(round(metadata.control_freq))
        if fps < 1:
            raise DcwmError(f"LeRobot needs an integer fps ≥ 1; this dataset runs at {metadata.control_freq:g} Hz")
        with _quiet():
            from lerobot.datasets.lerobot_dataset import LeRobotDataset

            self._ds = LeRobotDataset.create(
                self.repo_id,
                fps=fps,
                features=lerobot_features(metadata),
                root=self._partial,
                robot_type="sawyer" if metadata.suite == "metaworld" else None,
                use_videos=False,
            )
        self._closed = False

    def write(self, episode: Episode) -> None:
        try:
            self._write(episode)
        except DcwmError:
            raise
        except BaseException:
            self.abort()  # a full disk: give the space back at once, so the other formats can close whole
            raise

    def _write(self, episode: Episode) -> None:
        md = self.metadata
        where = f"episode {len(self._infos)}"
        md.check_writable(episode, where)
        T = episode.length
        zero_action = np.zeros(md.act_dim, np.float32)
        # LeRobot prints a failed frame write (a full disk) and goes on; dcwm stops at the first
        printed = io.StringIO()
        with _quiet(), contextlib.redirect_stdout(printed):
            for t in range(T + 1):
                last = t == T
                frame = {
                    STATE: episode.observations[t],
                    ACTION: zero_action if last else episode.actions[t],
                    REWARD: np.array([0.0 if last else episode.rewards[t]], np.float32),
                    DONE: np.array([not last and bool(episode.terminations[t] or episode.truncations[t])]),
                    TRUNCATED: np.array([not last and bool(episode.truncations[t])]),
                    SUCCESS: np.array([not last and bool(episode.success[t])]),
                    FINAL: np.array([last]),
                    "task": md.env_id,
                }
                for cam, frames in episode.images.items():
                    frame[IMAGE_PREFIX + cam] = frames[t]
                self._ds.add_frame(frame)
                if "Error writing image" in printed.getvalue():
                    raise OSError(printed.getvalue().splitlines()[0])
            self._ds.save_episode()
        self._infos.append(dict(episode.info))

    def close(self, complete: bool = True) -> None:
        """Finalize and move into place, also after a producer stopped early: the finished episodes are kept."""
        if self._closed:
            return
        try:
            with _quiet():
                self._ds.finalize()
            record = {
                "format": "dcwm-lerobot",
                "repo_id": self.repo_id,
                "metadata": json.loads(self.metadata.to_json()),
                "config": self._config_text,
                "episodes": self._infos,
            }
            (self._partial / DCWM_META).write_text(json.dumps(record, indent=1, sort_keys=True))
            images = self._partial / "images"  # LeRobot's per-frame PNG scratch space, already embedded in the parquet
            if images.is_dir() and not any(p.is_file() for p in images.rglob("*")):
                shutil.rmtree(images)
            replace_path(self._partial, self.path, self._overwrite)
            self._closed = True
        except BaseException:
            self.abort()  # LeRobot cannot finish (a full disk): nothing half-written is left, under either name
            if complete:
                raise

    def abort(self) -> None:
        """Drop everything written: nothing appears under the final name."""
        if not self._closed:
            self._closed = True
            try:
                with _quiet():
                    self._ds.finalize()  # closes LeRobot's parquet writers before their folder goes
            except BaseException:  # a full disk: drop the writers unclosed, so no destructor tries again at exit
                for owner in (self._ds, getattr(self._ds, "meta", None)):
                    if owner is not None:
                        owner.writer = None
                        getattr(owner, "metadata_buffer", []).clear()
            shutil.rmtree(self._partial, ignore_errors=True)

    def __enter__(self) -> LeRobotWriter:
        return self

    def __exit__(self, exc_type, *exc) -> None:
        # A `with` block that fails (a conversion refused half-way) leaves nothing; an explicit close() after an
        # interruption (what `collect` does) keeps the finished episodes.
        self.abort() if exc_type is not None else self.close()


def check_lerobot_folder(path: Path) -> dict:
    """Refuse, in one line, a folder LeRobot would fail on (or try to download for): returns its info.json."""
    import pyarrow.parquet as pq

    info_path = path / INFO
    if not (info_path.exists() or info_path.is_symlink()):
        raise DcwmError(f"{path} is not a LeRobot dataset: {INFO} is missing")
    try:
        info = json.loads(schema.read_text(info_path, INFO))
    except ValueError as exc:
        raise DcwmError(f"{path}: {INFO} is not valid JSON ({short(exc)})") from None
    version = info.get("codebase_version") if isinstance(info, dict) else None
    if version != CODEBASE_VERSION:
        raise DcwmError(f"{path} is LeRobot {version or '(no version)'}; dcwm reads LeRobot {CODEBASE_VERSION}")
    for folder in ("data", "meta/episodes"):
        files = sorted((path / folder).glob("*/*.parquet"))
        if not files:
            raise DcwmError(f"{path} is an incomplete LeRobot dataset: no parquet files in {folder}/")
        for file in files:
            schema.regular_file(file, "a parquet file")
            try:
                pq.read_metadata(file)
            except Exception:  # pyarrow raises ArrowInvalid / OSError for a missing footer or a cut file
                raise DcwmError(
                    f"{file} is not a finished parquet file (the writer never called finalize(), or the file is cut)"
                ) from None
    return info


class LeRobotReader:
    """Reads a dcwm-written LeRobot v3.0 folder through `lerobot.datasets.LeRobotDataset`, offline."""

    def __init__(self, path: Path) -> None:
        self.path = Path(path)
        where = str(self.path)
        self.info = check_lerobot_folder(self.path)
        dcwm_path = self.path / DCWM_META
        if not (dcwm_path.exists() or dcwm_path.is_symlink()):
            raise DcwmError(f"{self.path} is a LeRobot dataset but not one dcwm wrote ({DCWM_META} is missing)")
        try:
            record = json.loads(schema.read_text(dcwm_path, DCWM_META))
        except ValueError as exc:
            raise DcwmError(f"{self.path}: {DCWM_META} is not valid JSON ({short(exc)})") from None
        record = schema.lerobot_record(record, where)
        self.metadata = DatasetMetadata.from_dict(record["metadata"], where=where)
        schema.lerobot_info(self.info, where, self.metadata, lerobot_features(self.metadata))
        self.config_text = record.get("config", "")
        self._infos = list(record.get("episodes", []))
        self.complete = True  # a folder only gets its final name (and dcwm.json) after finalize()
        self.repo_id = record.get("repo_id") or "local/dataset"
        try:
            with _quiet():
                from lerobot.datasets.lerobot_dataset import LeRobotDataset

                self.dataset = LeRobotDataset(self.repo_id, root=self.path, video_backend="pyav")
                self._frames = self.dataset.hf_dataset.with_format("numpy")
                self._encoded = self.dataset.hf_dataset.with_format("arrow")  # image columns as stored: PNG bytes
                self._states = self._frames.select_columns(
                    [c for c in self._frames.column_names if not c.startswith(IMAGE_PREFIX)]
                )
                self._bounds = [(e["dataset_from_index"], e["dataset_to_index"]) for e in self.dataset.meta.episodes]
                columns = set(self._frames.column_names)
        except DcwmError:
            raise
        except (
            Exception
        ) as exc:  # anything LeRobot trips on in a damaged folder: its message, short, never its traceback
            raise DcwmError(f"{self.path}: LeRobot cannot load it ({type(exc).__name__}: {short(exc)})") from None
        missing = sorted(set(lerobot_features(self.metadata)) - columns)
        if missing:
            raise DcwmError(f"{self.path}: the parquet data lacks the column(s) {', '.join(missing)}")
        frames = len(self._frames)
        for i, (a, b) in enumerate(self._bounds):
            a = schema.integer(a, f"{where}: episode {i}'s dataset_from_index", 0, frames)
            b = schema.integer(b, f"{where}: episode {i}'s dataset_to_index", a + 1, frames)
            self._bounds[i] = (a, b)
        if len(self._infos) != len(self._bounds):
            raise DcwmError(
                f"{self.path}: {DCWM_META} lists {len(self._infos)} episodes, LeRobot has {len(self._bounds)}"
            )

    def __len__(self) -> int:
        return len(self._bounds)

    def frame_shapes(self, index: int) -> dict[str, tuple[int, ...]]:
        """camera → [n, H, W, 3] of episode `index`'s frames, from the headers of the PNGs in the parquet: no pixel
        is decoded. A frame that is a path instead of embedded bytes is refused (it would be read from anywhere)."""
        import pyarrow as pa

        start, stop = self._bounds[index]
        where = f"{self.path}: episode {index}'s"
        with _quiet():
            table = self._encoded[start:stop]
        out = {}
        for cam in self.metadata.cameras:
            column = table.column(IMAGE_PREFIX + cam).combine_chunks()
            if not pa.types.is_struct(column.type) or column.type.get_field_index("bytes") < 0:
                raise DcwmError(f"{where} column {IMAGE_PREFIX + cam} holds {column.type}, not embedded images")
            frames = column.field("bytes").to_pylist()
            if any(frame is None for frame in frames):
                raise DcwmError(
                    f"{where} column {IMAGE_PREFIX + cam} names an image file instead of embedding it; dcwm embeds "
                    "every frame and does not follow paths"
                )
            out[cam] = schema.encoded_frames_shape(frames, f"{where} {IMAGE_PREFIX + cam}")
        return out

    def episode(self, index: int, images: bool = True) -> Episode:
        """Episode `index`; its frames are decoded only with `images`, and only once their headers show the size the
        metadata gives (a frame of another size is refused in one line before any pixel is decoded)."""
        start, stop = self._bounds[index]
        if images:
            refused = self.metadata.frame_problems(self.frame_shapes(index))
            if refused:
                raise DcwmError(f"{self.path}: episode {index}: {refused[0]}; refused before decoding")
        with _quiet():
            rows = (self._frames if images else self._states)[start:stop]
        for column in lerobot_features(self.metadata):
            if column.startswith(IMAGE_PREFIX) and not images:
                continue
            kind = np.asarray(rows[column]).dtype.kind
            if kind not in ("u" if column.startswith(IMAGE_PREFIX) else "fiub"):
                raise DcwmError(
                    f"{self.path}: episode {index}'s column {column} holds {np.asarray(rows[column]).dtype} values, "
                    "not numbers"
                )
        final = np.asarray(rows[FINAL], bool).reshape(-1)
        if len(final) < 2 or not final[-1] or final[:-1].any():
            raise DcwmError(f"{self.path}: episode {index} does not end with exactly one final_observation frame")
        steps = slice(0, len(final) - 1)
        done = np.asarray(rows[DONE], bool).reshape(-1)[steps]
        truncated = np.asarray(rows[TRUNCATED], bool).reshape(-1)[steps]
        arrays = {
            "observations": np.asarray(rows[STATE]).reshape(len(final), -1),
            "actions": np.asarray(rows[ACTION]).reshape(len(final), -1)[steps],
            "rewards": np.asarray(rows[REWARD]).reshape(-1)[steps],
            "terminations": done & ~truncated,
            "truncations": truncated,
            "success": np.asarray(rows[SUCCESS], bool).reshape(-1)[steps],
        }
        frames = (
            {cam: np.asarray(rows[IMAGE_PREFIX + cam], np.uint8) for cam in self.metadata.cameras} if images else {}
        )
        return episode_from_arrays(arrays, frames, self._infos[index])

    def __iter__(self) -> Iterator[Episode]:
        for i in range(len(self)):
            yield self.episode(i)

    def close(self) -> None:
        self._frames = None  # type: ignore[assignment]

    def __enter__(self) -> LeRobotReader:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
