"""Minari datasets, written and read through the `minari` package itself (its HDF5 storage).

Layout (Minari's own): a folder named by the dataset id, `<root>/<name>-v<version>/`, holding
    data/main_data.hdf5   episode_<i> groups: observations (T+1), actions, rewards, terminations, truncations,
                          infos/success (T+1: the reset's False, then one per step), seed
    data/metadata.json    Minari's metadata (dataset_id, spaces, env_spec, totals) and, under `dcwm`, dcwm's
                          DatasetMetadata, resolved config and per-episode info
so `MINARI_DATASETS_PATH=<root>` makes `minari.load_dataset("<name>-v<version>")` read it, and its env_spec (the
entry point `dcwm_pipeline.envs.gymnasium_env:make_gymnasium_env`, the env id and protocol as kwargs) makes
`recover_environment()` rebuild the env the data came from: d3rlpy's `get_minari` reads a dcwm dataset whole.

Observations are a Box of the state, or with cameras a Dict {"state": Box, "images": Dict {camera: uint8
Box}}; images are stored raw (`jpeg_encoding=False`), because Minari's JPEG encoding changes pixels and dcwm's
formats convert into each other losslessly. A dataset Minari wrote without dcwm's record is read when its
spaces are 1-D Boxes: the env id comes from its env_spec (else its dataset id).

Crash safety: the writer builds the folder as `<path>.partial` and renames it when it closes, as LeRobot's does.
"""

from __future__ import annotations

import json
import shutil
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np

from dcwm_pipeline.data import schema
from dcwm_pipeline.data.episode import DatasetMetadata, Episode, episode_from_arrays
from dcwm_pipeline.data.files import prepare_output, replace_path
from dcwm_pipeline.envs.gymnasium_env import ENTRY_POINT as GYMNASIUM_ENTRY_POINT
from dcwm_pipeline.errors import DcwmError, short
from dcwm_pipeline.run_folder import already_exists

DCWM_KEY = "dcwm"


def _require_minari() -> None:
    """A missing `minari` package is a setup problem of this one format: say so in one line."""
    try:
        import minari  # noqa: F401
    except ImportError:
        raise DcwmError("the minari format needs the minari package: pip install 'minari[hdf5]==0.5.4'") from None


def is_minari_folder(path: Path) -> bool:
    """A Minari dataset folder (`<root>/<dataset id>`): it holds data/metadata.json."""
    return (Path(path) / "data" / "metadata.json").is_file()


def check_dataset_id(name: str) -> str:
    from minari.dataset.minari_dataset import DATASET_ID_RE

    match = DATASET_ID_RE.fullmatch(name)
    if not match or match.group("version") is None or match.group("namespace"):
        raise DcwmError(
            "a Minari dataset folder is named by its dataset id, <name>-v<version> with letters, digits, - and _ in "
            f"the name (e.g. reach-scripted-v0); got {name!r}"
        )
    return name


def spaces(metadata: DatasetMetadata):
    """Minari's (observation, action) spaces of a dcwm dataset."""
    from gymnasium import spaces as S

    state = S.Box(-np.inf, np.inf, (metadata.obs_dim,), np.float32)
    action = S.Box(-1.0, 1.0, (metadata.act_dim,), np.float32)
    if not metadata.cameras:
        return state, action
    h, w = metadata.image_size or (0, 0)
    images = S.Dict({cam: S.Box(0, 255, (h, w, 3), np.uint8) for cam in metadata.cameras})
    return S.Dict({"state": state, "images": images}), action


class MinariWriter:
    """Appends episodes to a new Minari dataset folder; `close()` records dcwm's metadata and moves it into place."""

    extension = "-v0"  # `collect` names the folder <stem>-v0: a Minari dataset id

    def __init__(self, path: Path, metadata: DatasetMetadata, config_text: str = "", overwrite: bool = False) -> None:
        _require_minari()
        from gymnasium.envs.registration import EnvSpec
        from minari.dataset.minari_storage import MinariStorage

        self.path = Path(path)
        self.dataset_id = check_dataset_id(self.path.name)
        if (self.path.exists() or self.path.is_symlink()) and not overwrite:
            raise already_exists(self.path)
        self.metadata, self._config_text, self._overwrite = metadata, config_text, overwrite
        self._infos: list[dict] = []
        self._partial = prepare_output(self.path.with_name(self.path.name + ".partial"), overwrite=True)
        self._partial.mkdir()
        observation_space, action_space = spaces(metadata)
        # The entry point and kwargs rebuild the env the data came from: `recover_environment()` works (d3rlpy's
        # get_minari too); the kwargs are the env id and the protocol (EnvConfig fields) of the episodes.
        env_spec = EnvSpec(
            id=metadata.env_id,
            entry_point=GYMNASIUM_ENTRY_POINT,
            max_episode_steps=metadata.max_episode_steps,
            kwargs={"env_id": metadata.env_id, **metadata.env_config},
        )
        self._storage = MinariStorage.new(
            self._partial / "data",
            observation_space=observation_space,
            action_space=action_space,
            env_spec=env_spec,
            data_format="hdf5",
            jpeg_encoding=False,
        )
        self._closed = False

    def write(self, episode: Episode) -> None:
        from minari.data_collector import EpisodeBuffer

        md = self.metadata
        where = f"episode {len(self._infos)}"
        md.check_writable(episode, where)
        observations: Any = episode.observations
        if md.cameras:
            observations = {"state": episode.observations, "images": {cam: episode.images[cam] for cam in md.cameras}}
        seed = episode.info.get("seed")
        try:
            self._storage.update_episodes(
                [
                    EpisodeBuffer(
                        id=len(self._infos),
                        seed=seed if isinstance(seed, int) else None,
                        observations=observations,
                        actions=episode.actions,
                        rewards=episode.rewards,
                        terminations=episode.terminations,
                        truncations=episode.truncations,
                        infos={"success": np.concatenate([[False], episode.success])},
                    )
                ]
            )
        except BaseException:
            self.abort()  # a full disk: give the space back, so the other formats can close whole
            raise
        self._infos.append(dict(episode.info))

    def close(self, complete: bool = True) -> None:
        """Record dcwm's metadata and move into place, also after a producer stopped early (finished episodes kept)."""
        if self._closed:
            return
        from minari import __version__

        try:
            self._storage.update_metadata(
                {
                    "dataset_id": self.dataset_id,
                    "minari_version": __version__,
                    "algorithm_name": str(self.metadata.policy.get("policy", "")),
                    "requirements": [],
                    "description": f"dcwm {self.metadata.env_id} dataset",
                    DCWM_KEY: {
                        "metadata": json.loads(self.metadata.to_json()),
                        "config": self._config_text,
                        "episodes": self._infos,
                    },
                }
            )
            replace_path(self._partial, self.path, self._overwrite)
            self._closed = True
        except BaseException:
            self.abort()
            if complete:
                raise

    def abort(self) -> None:
        """Drop everything written: nothing appears under the final name."""
        if not self._closed:
            self._closed = True
            shutil.rmtree(self._partial, ignore_errors=True)

    def __enter__(self) -> MinariWriter:
        return self

    def __exit__(self, exc_type, *exc) -> None:
        self.abort() if exc_type is not None else self.close()


def _foreign_metadata(dataset, where: str) -> DatasetMetadata:
    """dcwm's view of a dataset Minari (not dcwm) wrote: 1-D Box spaces, the env id from its env_spec."""
    from gymnasium import spaces as S

    obs, act = dataset.observation_space, dataset.action_space
    if not (isinstance(obs, S.Box) and len(obs.shape) == 1 and isinstance(act, S.Box) and len(act.shape) == 1):
        raise DcwmError(
            f"{where}: dcwm reads Minari datasets with 1-D Box observations and actions, got {obs} and {act}"
        )
    spec = dataset.env_spec
    env_id = spec.id if spec is not None else dataset.id
    suite, _, task = env_id.rpartition("/")
    max_steps = (
        spec.max_episode_steps
        if spec is not None and spec.max_episode_steps
        else max((len(e.rewards) for e in dataset.iterate_episodes()), default=1)
    )
    algorithm = dataset.storage.metadata.get("algorithm_name")
    return DatasetMetadata(
        env_id=env_id,
        suite=suite or "minari",
        task=task,
        obs_dim=int(obs.shape[0]),
        act_dim=int(act.shape[0]),
        action_repeat=1,
        control_freq=1.0,
        max_episode_steps=int(max_steps),
        has_success=False,
        policy={"policy": str(algorithm or "unknown")},
    )


class MinariReader:
    """Reads a Minari dataset folder (dcwm's or another writer's) through `minari.MinariDataset`."""

    def __init__(self, path: Path) -> None:
        _require_minari()
        from minari import MinariDataset

        self.path = Path(path)
        where = str(self.path)
        try:
            self.dataset = MinariDataset(self.path / "data")
        except Exception as exc:  # what Minari trips on in a damaged folder: its message, short
            raise DcwmError(f"{self.path}: Minari cannot load it ({type(exc).__name__}: {short(exc)})") from None
        record = self.dataset.storage.metadata.get(DCWM_KEY)
        if isinstance(record, dict) and "metadata" in record:
            self.metadata = DatasetMetadata.from_dict(record["metadata"], where=where)
            self.config_text = str(record.get("config", ""))
            self._infos = list(record.get("episodes", []))
        else:
            self.metadata = _foreign_metadata(self.dataset, where)
            self.config_text = ""
            self._infos = [{} for _ in range(self.dataset.total_episodes)]
        self.complete = True  # a folder gets its final name only when its writer closed
        if len(self._infos) != self.dataset.total_episodes:
            raise DcwmError(
                f"{where}: dcwm's record lists {len(self._infos)} episodes, Minari has {self.dataset.total_episodes}"
            )

    def __len__(self) -> int:
        return int(self.dataset.total_episodes)

    def frame_shapes(self, index: int) -> dict[str, tuple[int, ...]]:
        """camera → [T+1, H, W, 3] of episode `index`'s frames as main_data.hdf5 declares them: nothing is read."""
        import h5py

        from dcwm_pipeline.data.hdf5_io import _member

        if not self.metadata.cameras:
            return {}
        name = f"episode_{int(self.dataset.episode_indices[index])}"
        where = f"{self.path}: {name}"
        try:
            with h5py.File(self.path / "data" / "main_data.hdf5", "r") as f:
                out = {}
                for cam in self.metadata.cameras:
                    obj = _member(f, f"{name}/observations/images/{cam}")
                    if not isinstance(obj, h5py.Dataset):
                        raise DcwmError(f"{where}: observations/images/{cam} must be a dataset, not a group")
                    schema.check_array(
                        f"images/{cam}",
                        obj.shape or (),
                        obj.dtype,
                        schema.IMAGES,
                        where,
                        stored_bytes=obj.id.get_storage_size(),
                    )
                    out[cam] = tuple(obj.shape)
                return out
        except DcwmError:
            raise
        except Exception as exc:  # a missing group, a link, a damaged file: the data's problem, in one line
            raise DcwmError(
                f"{self.path}: episode {index} cannot be read, a corrupt or truncated Minari file "
                f"({type(exc).__name__}: {short(exc)})"
            ) from None

    def episode(self, index: int, images: bool = True) -> Episode:
        """Episode `index`; Minari reads its frames in any case (raw arrays, not encoded ones), so their declared
        size is checked first; `images=False` drops them."""
        refused = self.metadata.frame_problems(self.frame_shapes(index))
        if refused:
            raise DcwmError(f"{self.path}: episode {index}: {refused[0]}; refused before reading")
        try:  # Minari opens main_data.hdf5 only now: a damaged one is the data's problem, as for dcwm's HDF5
            data = self.dataset[index]
        except (OSError, RuntimeError, ValueError, KeyError) as exc:
            raise DcwmError(
                f"{self.path}: episode {index} cannot be read, a corrupt or truncated Minari file "
                f"({type(exc).__name__}: {short(exc)})"
            ) from None
        obs = data.observations
        frames = {}
        if isinstance(obs, dict):
            if images:
                frames = {cam: np.asarray(obs["images"][cam]) for cam in self.metadata.cameras}
            obs = obs["state"]
        infos = data.infos or {}
        T = len(data.rewards)
        success = np.asarray(infos["success"], bool)[1:] if "success" in infos else np.zeros(T, bool)
        arrays = {
            "observations": obs,
            "actions": data.actions,
            "rewards": data.rewards,
            "terminations": data.terminations,
            "truncations": data.truncations,
            "success": success,
        }
        return episode_from_arrays(arrays, frames, self._infos[index])

    def __iter__(self) -> Iterator[Episode]:
        for i in range(len(self)):
            yield self.episode(i)

    def close(self) -> None:
        pass

    def __enter__(self) -> MinariReader:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
