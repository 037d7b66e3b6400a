"""The canonical episode and dataset metadata that every format (HDF5, MCAP, LeRobot) stores losslessly."""

from __future__ import annotations

import dataclasses
import json
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np

from dcwm_pipeline import SCHEMA_VERSION, __version__
from dcwm_pipeline.errors import DcwmError

if TYPE_CHECKING:
    from dcwm_pipeline.envs.base import EnvSpec

STEP_FIELDS = ("actions", "rewards", "terminations", "truncations", "success")


@dataclass
class Episode:
    """One trajectory of T agent steps. Observations keep the final state (T+1 rows), as Minari does."""

    observations: np.ndarray  # [T+1, obs_dim] float32
    actions: np.ndarray  # [T, act_dim] float32 in [-1, 1]
    rewards: np.ndarray  # [T] float32
    terminations: np.ndarray  # [T] bool
    truncations: np.ndarray  # [T] bool
    success: np.ndarray  # [T] bool
    images: dict[str, np.ndarray] = field(default_factory=dict)  # camera -> [T+1, H, W, 3] uint8
    info: dict[str, Any] = field(default_factory=dict)  # seed, policy, noise, … (JSON-serialisable)

    @property
    def length(self) -> int:
        return int(self.actions.shape[0])

    @property
    def success_any(self) -> bool:
        return bool(self.success.any())

    @property
    def success_final(self) -> bool:
        return bool(self.success[-1]) if self.length and len(self.success) else False

    @property
    def total_return(self) -> float:
        return float(self.rewards.sum(dtype=np.float64))

    def problems(
        self,
        obs_dim: int | None = None,
        act_dim: int | None = None,
        frame_shapes: dict[str, tuple[int, ...]] | None = None,
    ) -> list[str]:
        """Everything wrong with this episode as short sentences (empty when it is valid).

        `frame_shapes` (camera → [n, H, W, C]) stands for frames a reader did not decode (`episode(images=False)`),
        so that their count is checked all the same."""
        out: list[str] = []
        obs, act = self.observations, self.actions
        T = act.shape[0] if act.ndim >= 1 else -1
        if obs.ndim != 2:
            return [f"observations must be 2-D [T+1, obs_dim], got shape {obs.shape}"]
        if act.ndim != 2:
            return [f"actions must be 2-D [T, act_dim], got shape {act.shape}"]
        if T < 1:
            out.append("episode has no steps")
        if obs.shape[0] != T + 1:
            out.append(f"observations have {obs.shape[0]} rows, expected T+1 = {T + 1}")
        if obs_dim is not None and obs.shape[1] != obs_dim:
            out.append(f"observation size {obs.shape[1]} != dataset obs_dim {obs_dim}")
        if act_dim is not None and act.shape[1] != act_dim:
            out.append(f"action size {act.shape[1]} != dataset act_dim {act_dim}")
        for name in ("rewards", "terminations", "truncations", "success"):
            arr = getattr(self, name)
            if arr.shape != (T,):
                out.append(f"{name} has shape {arr.shape}, expected ({T},)")
        if out:
            return out
        for name, arr in (("observations", obs), ("actions", act), ("rewards", self.rewards)):
            bad = ~np.isfinite(arr)
            if bad.any():
                row = int(np.argwhere(bad)[0][0])
                out.append(f"{name} has {int(bad.sum())} non-finite values (first at row {row})")
        if np.isfinite(act).all() and (np.abs(act) > 1.0 + 1e-6).any():
            out.append(f"actions leave [-1, 1] (max |a| = {float(np.abs(act).max()):.3g})")
        done = self.terminations.astype(bool) | self.truncations.astype(bool)
        if T >= 1 and not done[-1]:
            out.append("last step is neither terminated nor truncated")
        if T >= 2 and done[:-1].any():
            out.append(f"episode ends early: step {int(np.argmax(done[:-1]))} is terminal but is not the last")
        if T >= 1 and (self.terminations.astype(bool) & self.truncations.astype(bool)).any():
            out.append("a step is both terminated and truncated")
        shapes = frame_shapes
        if shapes is None:
            shapes = {}
            for cam, frames in self.images.items():
                if frames.dtype != np.uint8 or frames.ndim != 4 or frames.shape[-1] != 3:
                    out.append(f"images/{cam} must be uint8 [T+1, H, W, 3], got {frames.dtype} {frames.shape}")
                else:
                    shapes[cam] = frames.shape
        for cam, shape in shapes.items():
            if shape[0] != T + 1:
                out.append(f"images/{cam} has {shape[0]} frames, expected T+1 = {T + 1}")
        return out

    def frame_shapes(self) -> dict[str, tuple[int, ...]]:
        """camera → the shape of its frames array."""
        return {cam: tuple(frames.shape) for cam, frames in self.images.items()}

    def check(
        self,
        obs_dim: int | None = None,
        act_dim: int | None = None,
        where: str = "episode",
        cameras: Sequence[str] | None = None,
    ) -> None:
        """Raise the first problem; with `cameras`, also when the episode's cameras are not the dataset's."""
        problems = self.problems(obs_dim, act_dim)
        if problems:
            raise DcwmError(f"{where}: {problems[0]}" + (f" (+{len(problems) - 1} more)" if len(problems) > 1 else ""))
        if cameras is not None and set(self.images) != set(cameras):
            raise DcwmError(f"{where} has cameras {sorted(self.images)}, dataset has {sorted(cameras)}")


def episode_from_arrays(
    arrays: dict[str, np.ndarray], images: dict[str, np.ndarray] | None = None, info: dict[str, Any] | None = None
) -> Episode:
    """Build an Episode from raw arrays with canonical dtypes (the readers' common path)."""
    return Episode(
        observations=np.asarray(arrays["observations"], dtype=np.float32),
        actions=np.asarray(arrays["actions"], dtype=np.float32),
        rewards=np.asarray(arrays["rewards"], dtype=np.float32),
        terminations=np.asarray(arrays["terminations"], dtype=bool),
        truncations=np.asarray(arrays["truncations"], dtype=bool),
        success=np.asarray(arrays["success"], dtype=bool),
        images={k: np.asarray(v, dtype=np.uint8) for k, v in (images or {}).items()},
        info=dict(info or {}),
    )


@dataclass(frozen=True)
class DatasetMetadata:
    """Describes a whole dataset: where it came from and how to read it. Stored as JSON in every format."""

    env_id: str
    suite: str
    task: str
    obs_dim: int
    act_dim: int
    action_repeat: int
    control_freq: float
    max_episode_steps: int  # agent steps
    has_success: bool = True
    cameras: tuple[str, ...] = ()
    image_size: tuple[int, int] | None = None  # (H, W)
    policy: dict[str, Any] = field(default_factory=dict)  # name, noise, epsilon, …
    env_config: dict[str, Any] = field(default_factory=dict)
    seed: int | None = None
    dcwm_version: str = __version__
    schema_version: str = SCHEMA_VERSION

    @classmethod
    def for_env(cls, spec: EnvSpec, **fields: Any) -> DatasetMetadata:
        """The metadata of episodes rolled out in the environment an `envs.EnvSpec` describes; `fields` gives the
        rest (cameras, image size, policy, seed, …)."""
        return cls(
            env_id=spec.env_id,
            suite=spec.suite,
            task=spec.task,
            obs_dim=spec.obs_dim,
            act_dim=spec.act_dim,
            action_repeat=spec.action_repeat,
            control_freq=spec.control_freq,
            max_episode_steps=spec.episode_length,
            has_success=spec.has_success,
            **fields,
        )

    def to_json(self) -> str:
        data = dataclasses.asdict(self)
        data["cameras"] = list(self.cameras)
        data["image_size"] = list(self.image_size) if self.image_size else None
        return json.dumps(data, sort_keys=True)

    @classmethod
    def from_json(cls, text: str, where: str = "dataset") -> DatasetMetadata:
        try:
            data = json.loads(text)
        except (TypeError, ValueError):
            raise DcwmError(f"{where}: dataset metadata is not valid JSON") from None
        return cls.from_dict(data, where)

    @classmethod
    def from_dict(cls, data: Any, where: str = "dataset") -> DatasetMetadata:
        """From a JSON record, each field checked against the writer's schema (`data.schema.metadata_fields`)."""
        from dcwm_pipeline.data.schema import metadata_fields

        if not isinstance(data, dict):
            raise DcwmError(f"{where}: dataset metadata must be a JSON object")
        names = {f.name for f in dataclasses.fields(cls)}
        required = {
            f.name
            for f in dataclasses.fields(cls)
            if f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING
        }
        missing = sorted(required - set(data))
        if missing:
            raise DcwmError(f"{where}: dataset metadata lacks {', '.join(missing)}")
        data = metadata_fields(data, where)
        return cls(**{k: v for k, v in data.items() if k in names})  # newer writers may add keys

    def frame_problems(self, frame_shapes: dict[str, tuple[int, ...]], unlisted: bool = True) -> list[str]:
        """Frames no reader should decode: of another size than `image_size` (a PNG of a few kilobytes can hold
        a 3000×3000 frame), or, with `unlisted`, of a camera the metadata does not list (no size to hold it to)."""
        out = []
        for cam, shape in frame_shapes.items():
            if cam not in self.cameras:
                if unlisted:
                    out.append(
                        f"images/{cam} is a camera the metadata does not list ({', '.join(self.cameras) or 'none'})"
                    )
            elif shape[0] and tuple(shape[1:3]) != tuple(self.image_size or ()):
                h, w = self.image_size or (0, 0)
                out.append(f"images/{cam} frames are {shape[1]}×{shape[2]} px, the metadata's image_size is {h}×{w}")
        return out

    def check_writable(self, episode: Episode, where: str) -> None:
        """What every writer refuses before it writes an episode: other sizes, other cameras, or frames of another
        size than `image_size` (a reader would refuse them, so the file would hold an episode no one can read)."""
        episode.check(self.obs_dim, self.act_dim, where=where, cameras=self.cameras)
        problems = self.frame_problems(episode.frame_shapes())
        if problems:
            raise DcwmError(f"{where}: {problems[0]}" + (f" (+{len(problems) - 1} more)" if len(problems) > 1 else ""))

    def episode_problems(self, episode: Episode, frame_shapes: dict[str, tuple[int, ...]] | None = None) -> list[str]:
        """Episode problems, including a mismatch with this dataset's sizes and cameras; `frame_shapes` stands for
        frames the reader did not decode (see `Episode.problems`)."""
        out = episode.problems(self.obs_dim, self.act_dim, frame_shapes)
        shapes = episode.frame_shapes() if frame_shapes is None else frame_shapes
        if set(shapes) != set(self.cameras):
            out.append(f"episode cameras {sorted(shapes)} != dataset cameras {sorted(self.cameras)}")
        out += self.frame_problems({cam: shape for cam, shape in shapes.items() if len(shape) == 4}, unlisted=False)
        if episode.length > self.max_episode_steps:
            out.append(f"episode has {episode.length} steps, more than max_episode_steps {self.max_episode_steps}")
        return out
