"""A corpus of hostile inputs (issue 14): malformed datasets, checkpoints and config values, built with the
format libraries directly (h5py, mcap, pyarrow, safetensors, plain bytes), as a hostile user or a bad disk would.

`build_corpus(root)` writes every case under `root/cases/` and returns them; each case names what it is, its
kind (which readers it is fed to) and its path (or, for config cases, the `--set`/flag values). Random cases
(truncations, byte flips, type swaps) use a fixed seed, so the corpus is the same on every run.

`python tests/hostile_corpus.py [ROOT]` builds it and runs every reader on every case in-process
(`hostile_readers.run_case`), printing the cases that fail — the counts issue 14 reports.
"""

from __future__ import annotations

import dataclasses
import json
import os
import shutil
import sys
import time
import traceback
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import h5py
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from dcwm_pipeline.data import HDF5Writer, MCAPWriter  # noqa: E402
from dcwm_pipeline.data.episode import DatasetMetadata, Episode  # noqa: E402

SEED = 1414
OBS, ACT, T = 3, 2, 6
CAMERA = "cam"
METADATA = DatasetMetadata(
    env_id="mw/test",
    suite="metaworld",
    task="test",
    obs_dim=OBS,
    act_dim=ACT,
    action_repeat=2,
    control_freq=40.0,
    max_episode_steps=T,
    cameras=(CAMERA,),
    image_size=(8, 8),
)
PLAIN = dataclasses.replace(METADATA, cameras=(), image_size=None)


TOLERATED = {  # hand-made cases that a reader may rightly accept, and why
    "hdf5/episode_a_dataset": "past the recorded episode count it is what a killed writer leaves: validate warns, "
    "the other readers skip it",
}


@dataclass
class Case:
    name: str
    kind: str  # hdf5 | mcap | lerobot | path (datasets) · checkpoint · agent_set · flags
    path: Path | None = None
    values: dict[str, Any] = field(default_factory=dict)  # config cases: the values given

    @property
    def must_refuse(self) -> str:
        """ "all": every reader must refuse it (a bad value); "any": at least one must (a file that is wrong);
        "": none need to (the good bases, and random damage that may miss everything that matters)."""
        if self.kind in ("agent_set", "flags"):
            return "all"
        if (
            self.name in TOLERATED
            or self.name.endswith(("/base", "/base_with_camera", "/handmade_good"))
            or "/truncated_at_" in self.name
            or "_overwritten" in self.name
        ):
            return ""
        return "any"


def episode(seed: int, images: bool = True) -> Episode:
    rng = np.random.default_rng(seed)
    trunc = np.zeros(T, bool)
    trunc[-1] = True
    frames = {CAMERA: rng.integers(0, 255, (T + 1, 8, 8, 3), dtype=np.uint8)} if images else {}
    return Episode(
        rng.normal(size=(T + 1, OBS)).astype(np.float32),
        rng.uniform(-1, 1, (T, ACT)).astype(np.float32),
        rng.normal(size=T).astype(np.float32),
        np.zeros(T, bool),
        trunc,
        rng.random(T) < 0.5,
        frames,
        info={"seed": seed},
    )


def write_base(writer_cls, path: Path, metadata: DatasetMetadata = METADATA, episodes: int = 2) -> Path:
    with writer_cls(path, metadata) as writer:
        for s in range(episodes):
            writer.write(episode(s, images=bool(metadata.cameras)))
    return path


BOMB_SIDE = 3000


def png(size: tuple[int, int], value: int | None = None) -> bytes:
    """A PNG of `size` (H, W): one colour when `value` is given (it compresses to almost nothing), else noise."""
    import io

    from PIL import Image

    h, w = size
    pixels = (
        np.full((h, w, 3), value, np.uint8)
        if value is not None
        else np.random.default_rng(h * w).integers(0, 255, (h, w, 3), dtype=np.uint8)
    )
    buf = io.BytesIO()
    Image.fromarray(pixels).save(buf, format="PNG", compress_level=9)
    return buf.getvalue()


_BOMB: list[bytes] = []


def bomb_png() -> bytes:
    """A BOMB_SIDE² PNG of one colour, made once per process (encoding it takes a second)."""
    if not _BOMB:
        _BOMB.append(png((BOMB_SIDE, BOMB_SIDE), value=77))
    return _BOMB[0]


WRONG_VALUES: list[Any] = ["text", ["a", 1], {"k": 1}, 2_000_000_000_000, -7, 1.5, None, float("nan"), True, "\udcff"]


def _swap(data: dict, key: str, value: Any) -> dict:
    return {**data, key: value}


# ------------------------------------------------------------------------------------------------ HDF5


def _hdf5_cases(base: Path, root: Path, rng: np.random.Generator) -> list[Case]:
    cases: list[Case] = []

    def case(name: str, edit: Callable[[h5py.File], None]) -> None:
        path = root / f"{name}.hdf5"
        shutil.copy(base, path)
        with h5py.File(path, "a") as f:
            edit(f)
        cases.append(Case(f"hdf5/{name}", "hdf5", path))

    def replace(group: str, name: str, data: Any, **kw) -> Callable[[h5py.File], None]:
        def edit(f: h5py.File) -> None:
            g = f[group]
            del g[name]
            g.create_dataset(name, data=data, **kw)
            if "sha256" in g.attrs:
                del g.attrs["sha256"]

        return edit

    def undigest(f: h5py.File, group: str = "episode_0") -> None:
        if "sha256" in f[group].attrs:
            del f[group].attrs["sha256"]

    def images_dataset(f: h5py.File) -> None:
        del f["episode_0/images"]
        f["episode_0"].create_dataset("images", data=np.zeros((T + 1, 8, 8, 3), np.uint8))
        undigest(f)

    case("images_a_dataset", images_dataset)
    case("string_observations", replace("episode_0", "observations", np.array([b"x" * 4] * (T + 1))))
    case("scalar_actions", replace("episode_0", "actions", 1.0))
    case("scalar_rewards", replace("episode_0", "rewards", 0.5))
    case("complex_actions", replace("episode_0", "actions", np.ones((T, ACT), np.complex64)))
    case(
        "object_dtype_compound", replace("episode_0", "observations", np.zeros(T + 1, dtype=[("a", "f4"), ("b", "i4")]))
    )
    case("3d_observations", replace("episode_0", "observations", np.zeros((T + 1, OBS, 2), np.float32)))
    case("ragged_rows", replace("episode_0", "observations", np.zeros((T + 5, OBS), np.float32)))
    case("wrong_obs_dim", replace("episode_0", "observations", np.zeros((T + 1, OBS + 4), np.float32)))
    case("images_wrong_shape", replace("episode_0/images", CAMERA, np.zeros((T + 1, 8, 8), np.uint8)))
    case("images_float", replace("episode_0/images", CAMERA, np.zeros((T + 1, 8, 8, 3), np.float64)))
    case("images_string", replace("episode_0/images", CAMERA, np.array([b"img"] * (T + 1))))

    def huge(name: str, shape: tuple, dtype: str = "f4") -> Callable[[h5py.File], None]:
        def edit(f: h5py.File) -> None:
            g = f["episode_0"]
            del g[name]
            g.create_dataset(
                name,
                shape=shape,
                dtype=dtype,
                chunks=(1024, *shape[1:]) if len(shape) > 1 else (1 << 16,),
                compression="gzip",
            )
            undigest(f)

        return edit

    case("huge_declared_observations", huge("observations", (2_000_000_000, OBS)))

    def huge_contiguous(f: h5py.File) -> None:  # no chunks: space is allocated only when written, so none is
        g = f["episode_0"]
        del g["observations"]
        g.create_dataset("observations", shape=(2_000_000_000, OBS), dtype="f4")
        undigest(f)

    case("huge_declared_contiguous", huge_contiguous)
    case("huge_declared_actions", huge("actions", (2_000_000_000, ACT)))
    case("huge_declared_rewards", huge("rewards", (2_000_000_000,)))

    def huge_images(f: h5py.File) -> None:
        g = f["episode_0/images"]
        del g[CAMERA]
        g.create_dataset(CAMERA, shape=(100_000, 1024, 1024, 3), dtype="u1", chunks=(1, 64, 64, 3), compression="gzip")
        undigest(f)

    case("huge_declared_images", huge_images)

    def attr(key: str, value: Any, where: str = "/") -> Callable[[h5py.File], None]:
        def edit(f: h5py.File) -> None:
            f[where].attrs[key] = value

        return edit

    case("metadata_not_utf8", attr("metadata", np.void(b'\xff\xfe{"env_id": \x80}')))
    case("metadata_bytes_not_utf8", attr("metadata", b"\xff\xfe\x80\x81"))
    case("metadata_an_int", attr("metadata", 5))
    case("metadata_a_list_json", attr("metadata", "[1, 2]"))
    case("metadata_array", attr("metadata", np.arange(4)))
    case("config_not_utf8", attr("config", b"\xff\xfe\x80"))
    case("info_not_utf8", attr("info", b"\xff\x80", "episode_0"))
    case("info_a_list", attr("info", "[1, 2, 3]", "episode_0"))
    case("info_not_json", attr("info", "{nope", "episode_0"))
    case("total_episodes_string", attr("total_episodes", "many"))
    case("total_episodes_huge", attr("total_episodes", 2**62))
    case("total_episodes_negative", attr("total_episodes", -3))
    case("complete_a_string", attr("complete", "yes please"))
    case("length_attr_string", attr("length", "long", "episode_0"))
    case("sha256_garbage", attr("sha256", "[1, 2]", "episode_0"))
    case("sha256_not_json", attr("sha256", "{{{", "episode_0"))

    md = json.loads(METADATA.to_json())
    for key, value in [
        ("obs_dim", "3"),
        ("obs_dim", 10**12),
        ("obs_dim", -1),
        ("obs_dim", 2.5),
        ("act_dim", "two"),
        ("act_dim", 0),
        ("cameras", 5),
        ("cameras", [1, 2]),
        ("cameras", "cam"),
        ("image_size", 8),
        ("image_size", [8]),
        ("image_size", ["a", "b"]),
        ("image_size", [10**9, 10**9]),
        ("control_freq", "fast"),
        ("control_freq", 0),
        ("control_freq", -40),
        ("policy", ["a"]),
        ("policy", "scripted"),
        ("env_config", 3),
        ("max_episode_steps", "x"),
        ("max_episode_steps", 0),
        ("action_repeat", None),
        ("action_repeat", 0),
        ("has_success", "no"),
        ("env_id", 7),
        ("task", ["t"]),
        ("suite", None),
        ("seed", "s"),
        ("seed", [1]),
        ("schema_version", 3),
    ]:
        case(
            f"metadata_{key}_{type(value).__name__}_{str(value)[:8]}",
            attr("metadata", json.dumps(_swap(md, key, value))),
        )
    for key in ("env_id", "obs_dim", "act_dim"):
        case(f"metadata_without_{key}", attr("metadata", json.dumps({k: v for k, v in md.items() if k != key})))

    def infos_a_list(f: h5py.File) -> None:
        del f["episode_0/infos"]
        f["episode_0"].create_dataset("infos", data=np.zeros(T, bool))
        undigest(f)

    case("infos_a_dataset", infos_a_list)

    def drop(name: str) -> Callable[[h5py.File], None]:
        def edit(f: h5py.File) -> None:
            del f[f"episode_0/{name}"]
            undigest(f)

        return edit

    for name in ("observations", "actions", "rewards", "terminations", "infos/success", f"images/{CAMERA}", "images"):
        case(f"missing_{name.replace('/', '_')}", drop(name))

    def camera_extra(f: h5py.File) -> None:
        f["episode_0/images"].create_dataset("other", data=np.zeros((T + 1, 8, 8, 3), np.uint8))
        undigest(f)

    case("extra_camera", camera_extra)

    def episode_a_dataset(f: h5py.File) -> None:
        f.create_dataset("episode_7", data=np.zeros(3))

    case("episode_a_dataset", episode_a_dataset)

    def soft_link(f: h5py.File) -> None:
        del f["episode_0/actions"]
        f["episode_0/actions"] = h5py.SoftLink("/episode_1/actions")

    case("soft_link", soft_link)

    def nan_values(f: h5py.File) -> None:
        obs = f["episode_0/observations"][()]
        obs[1, 1] = np.nan
        f["episode_0/observations"][...] = obs
        undigest(f)

    case("nan_observation_undigested", nan_values)

    def past_max_episode_steps(f: h5py.File) -> None:  # readable, digests intact, but invalid: T = 6 > 3
        f.attrs["metadata"] = dataclasses.replace(METADATA, max_episode_steps=3).to_json()

    case("episodes_past_max_episode_steps", past_max_episode_steps)
    # raw frames of one colour, 512² where the metadata says 8 px: gzip stores 38 MB in a few kilobytes
    case(
        "images_larger_than_metadata",
        replace(
            "episode_0/images",
            CAMERA,
            np.full((T + 1, 512, 512, 3), 77, np.uint8),
            chunks=(1, 512, 512, 3),
            compression="gzip",
            compression_opts=9,
        ),
    )
    return cases


# ------------------------------------------------------------------------------------------------ MCAP


def _write_mcap(
    path: Path,
    metadata_json: str | None,
    episodes: list[dict[str, list]],
    topics: tuple[str, ...] = ("/observation/state", "/action", "/reward", "/episode"),
    frame: bytes | None = None,
) -> Path:
    """An MCAP written with the mcap library directly: `episodes` as lists of raw message dicts per topic, and
    `frame` (encoded image bytes) as camera CAMERA's frame at every observation."""
    from mcap.writer import Writer

    from dcwm_pipeline.data.mcap_io import _Messages

    m = _Messages()
    with open(path, "wb") as fh:
        w = Writer(fh)
        w.start(profile="dcwm", library="hostile")
        sid = w.register_schema("dcwm.Vector", "protobuf", m.dcwm_schema)
        channels = {t: w.register_channel(t, "protobuf", sid) for t in topics}
        if frame is not None:
            image_schema = w.register_schema("foxglove.CompressedImage", "protobuf", m.image_schema)
            channels[f"/observation/images/{CAMERA}"] = w.register_channel(
                f"/observation/images/{CAMERA}", "protobuf", image_schema
            )
        if metadata_json is not None:
            w.add_metadata("dcwm.dataset", {"metadata": metadata_json})
        t = 0
        for e, ep in enumerate(episodes):

            def put(topic: str, data: bytes) -> None:
                nonlocal t
                if topic in channels:
                    w.add_message(channels[topic], t, data, t)
                    t += 1

            put(
                "/episode", m.EpisodeEvent(episode=e, event="start", info_json=ep.get("info", "{}")).SerializeToString()
            )
            for k, obs in enumerate(ep["obs"]):
                put("/observation/state", m.Vector(episode=e, step=k, data=obs).SerializeToString())
                if frame is not None:
                    put(
                        f"/observation/images/{CAMERA}",
                        m.CompressedImage(frame_id=CAMERA, format="png", data=frame).SerializeToString(),
                    )
                if k < len(ep["act"]):
                    put("/action", m.Vector(episode=e, step=k, data=ep["act"][k]).SerializeToString())
                if k < len(ep["rew"]):
                    r, done = ep["rew"][k]
                    put("/reward", m.Reward(episode=e, step=k, reward=r, truncated=done).SerializeToString())
            put("/episode", m.EpisodeEvent(episode=e, event="end", info_json="{}").SerializeToString())
        w.finish()
    return path


def _mcap_episode(
    obs_rows: list[int] | None = None, act_rows: list[int] | None = None, steps: int = T
) -> dict[str, list]:
    rng = np.random.default_rng(steps)
    obs = [rng.normal(size=n).tolist() for n in (obs_rows or [OBS] * (steps + 1))]
    act = [rng.uniform(-1, 1, n).tolist() for n in (act_rows or [ACT] * steps)]
    rew = [(0.1, k == steps - 1) for k in range(steps)]
    return {"obs": obs, "act": act, "rew": rew}


def _mcap_cases(base: Path, root: Path, rng: np.random.Generator) -> list[Case]:
    cases: list[Case] = []
    md = PLAIN.to_json()

    def case(name: str, path: Path) -> None:
        cases.append(Case(f"mcap/{name}", "mcap", path))

    good = [_mcap_episode(), _mcap_episode()]
    case("handmade_good", _write_mcap(root / "handmade_good.mcap", md, good))
    case(
        "no_action_topic", _write_mcap(root / "no_action.mcap", md, good, ("/observation/state", "/reward", "/episode"))
    )
    case("no_state_topic", _write_mcap(root / "no_state.mcap", md, good, ("/action", "/reward", "/episode")))
    case(
        "no_reward_topic", _write_mcap(root / "no_reward.mcap", md, good, ("/observation/state", "/action", "/episode"))
    )
    case(
        "no_episode_topic",
        _write_mcap(root / "no_episode.mcap", md, good, ("/observation/state", "/action", "/reward")),
    )
    case("no_metadata", _write_mcap(root / "no_metadata.mcap", None, good))
    case(
        "ragged_observations",
        _write_mcap(root / "ragged_obs.mcap", md, [_mcap_episode(obs_rows=[3, 3, 5, 3, 1, 3, 3])]),
    )
    case("ragged_actions", _write_mcap(root / "ragged_act.mcap", md, [_mcap_episode(act_rows=[2, 2, 7, 2, 2, 0])]))
    case(
        "empty_vectors",
        _write_mcap(root / "empty_vectors.mcap", md, [_mcap_episode(obs_rows=[0] * 7, act_rows=[0] * 6)]),
    )
    case("wrong_obs_dim", _write_mcap(root / "wrong_obs_dim.mcap", md, [_mcap_episode(obs_rows=[9] * 7)]))
    case("no_steps", _write_mcap(root / "no_steps.mcap", md, [{"obs": [[0.0] * OBS], "act": [], "rew": []}]))
    case("info_a_list", _write_mcap(root / "info_list.mcap", md, [{**_mcap_episode(), "info": "[1, 2]"}]))
    case("info_not_json", _write_mcap(root / "info_bad.mcap", md, [{**_mcap_episode(), "info": "{oops"}]))
    case("metadata_not_json", _write_mcap(root / "md_bad.mcap", "{not json", good))
    case("metadata_a_list", _write_mcap(root / "md_list.mcap", "[1]", good))
    mdd = json.loads(md)
    for key, value in [
        ("act_dim", "2"),
        ("obs_dim", 10**12),
        ("obs_dim", 0),
        ("cameras", 7),
        ("control_freq", "x"),
        ("control_freq", 0),
        ("image_size", 8),
        ("policy", [1]),
        ("max_episode_steps", -1),
        ("env_config", "cfg"),
    ]:
        case(
            f"metadata_{key}_{str(value)[:6]}",
            _write_mcap(root / f"md_{key}_{str(value)[:6]}.mcap", json.dumps(_swap(mdd, key, value)), good),
        )
    # images listed in the metadata but not in the file, and PNG garbage
    with_cams = json.dumps(_swap(_swap(mdd, "cameras", [CAMERA]), "image_size", [8, 8]))
    case("camera_listed_absent", _write_mcap(root / "cam_absent.mcap", with_cams, good))
    # a decompression bomb: 3000×3000 PNGs of one colour (~33 KB each, 27 MB decoded) where the metadata says 8 px
    case("decompression_bomb", _write_mcap(root / "bomb.mcap", with_cams, good, frame=bomb_png()))
    case("frames_other_size", _write_mcap(root / "frames_16px.mcap", with_cams, good, frame=png((16, 16))))
    case("frames_not_an_image", _write_mcap(root / "frames_garbage.mcap", with_cams, good, frame=b"GIF89a" + bytes(40)))
    case("camera_unlisted", _write_mcap(root / "cam_unlisted.mcap", md, good, frame=png((8, 8))))
    data = base.read_bytes()
    return cases + _byte_cases("mcap", data, root, rng)


def _byte_cases(
    kind: str, data: bytes, root: Path, rng: np.random.Generator, n_cut: int = 10, n_flip: int = 10
) -> list[Case]:
    """Random truncations and overwritten blocks (fuzzed headers among them) of a real file, with a fixed seed."""
    cases = []
    ext = {"hdf5": ".hdf5", "mcap": ".mcap"}[kind]
    cuts = sorted(set(int(x) for x in rng.integers(1, len(data), n_cut))) + [8, 9, 16]
    for cut in cuts:
        path = root / f"cut{cut}{ext}"
        path.write_bytes(data[:cut])
        cases.append(Case(f"{kind}/truncated_at_{cut}", kind, path))
    for i in range(n_flip):
        at = int(rng.integers(8, 512)) if i < n_flip // 2 else int(rng.integers(8, len(data) - 64))
        size = int(rng.integers(1, 64))
        blob = bytearray(data)
        blob[at : at + size] = rng.integers(0, 256, size, dtype=np.uint8).tobytes()
        path = root / f"flip{i}_{at}{ext}"
        path.write_bytes(bytes(blob))
        cases.append(Case(f"{kind}/bytes_{at}_{size}_overwritten", kind, path))
    return cases


# ------------------------------------------------------------------------------------------------ LeRobot


def _lerobot_cases(base: Path, root: Path, rng: np.random.Generator) -> list[Case]:
    cases: list[Case] = []

    def case(name: str, edit: Callable[[Path], None]) -> None:
        path = root / f"{name}.lerobot"
        shutil.copytree(base, path)
        edit(path)
        cases.append(Case(f"lerobot/{name}", "lerobot", path))

    def dcwm_json(change: Callable[[dict], Any]) -> Callable[[Path], None]:
        def edit(path: Path) -> None:
            f = path / "meta" / "dcwm.json"
            record = json.loads(f.read_text())
            f.write_text(json.dumps(change(record)))

        return edit

    case("episodes_a_string", dcwm_json(lambda r: _swap(r, "episodes", "many")))
    case("episodes_of_strings", dcwm_json(lambda r: _swap(r, "episodes", ["a", "b"])))
    case("episodes_too_few", dcwm_json(lambda r: _swap(r, "episodes", r["episodes"][:1])))
    case("record_a_list", dcwm_json(lambda r: [r]))
    case("metadata_a_string", dcwm_json(lambda r: _swap(r, "metadata", "md")))
    case("config_a_dict", dcwm_json(lambda r: _swap(r, "config", {"a": 1})))
    case("repo_id_traversal", dcwm_json(lambda r: _swap(r, "repo_id", "../../../etc")))
    case("repo_id_a_list", dcwm_json(lambda r: _swap(r, "repo_id", [1])))
    case("camera_listed_absent", dcwm_json(lambda r: _swap(r, "metadata", _swap(r["metadata"], "cameras", ["ghost"]))))
    for key, value in [
        ("obs_dim", "3"),
        ("act_dim", 10**12),
        ("cameras", 3),
        ("image_size", "8x8"),
        ("control_freq", "x"),
        ("policy", 1),
    ]:
        case(
            f"metadata_{key}_{str(value)[:6]}",
            dcwm_json(lambda r, k=key, v=value: _swap(r, "metadata", _swap(r["metadata"], k, v))),
        )

    def info_json(change: Callable[[dict], Any]) -> Callable[[Path], None]:
        def edit(path: Path) -> None:
            f = path / "meta" / "info.json"
            f.write_text(json.dumps(change(json.loads(f.read_text()))))

        return edit

    case("info_features_a_list", info_json(lambda i: _swap(i, "features", [1])))
    case("info_fps_a_string", info_json(lambda i: _swap(i, "fps", "fast")))
    case("info_total_episodes_huge", info_json(lambda i: _swap(i, "total_episodes", 10**12)))
    case("info_not_json", lambda p: (p / "meta" / "info.json").write_text("{"))
    case("info_a_list", info_json(lambda i: [i]))

    def other_columns(path: Path) -> None:
        import pyarrow as pa
        import pyarrow.parquet as pq

        for file in (path / "data").glob("*/*.parquet"):
            pq.write_table(pa.table({"x": list(range(T + 1)), "y": ["a"] * (T + 1)}), file)

    case("parquet_other_columns", other_columns)

    def state_strings(path: Path) -> None:
        import pyarrow.parquet as pq

        for file in (path / "data").glob("*/*.parquet"):
            table = pq.read_table(file)
            i = table.schema.get_field_index("observation.state")
            import pyarrow as pa

            table = table.set_column(i, "observation.state", pa.array([["x"] * OBS] * table.num_rows))
            pq.write_table(table, file)

    case("parquet_state_strings", state_strings)

    def cut_parquet(path: Path) -> None:
        for file in (path / "data").glob("*/*.parquet"):
            file.write_bytes(file.read_bytes()[:100])

    case("parquet_cut", cut_parquet)

    def episodes_meta_garbage(path: Path) -> None:
        import pyarrow as pa
        import pyarrow.parquet as pq

        for file in (path / "meta" / "episodes").glob("*/*.parquet"):
            table = pq.read_table(file)
            i = table.schema.get_field_index("dataset_to_index")
            table = table.set_column(i, "dataset_to_index", pa.array([10**9] * table.num_rows))
            pq.write_table(table, file)

    case("episode_bounds_huge", episodes_meta_garbage)

    def fifo_info(path: Path) -> None:
        (path / "meta" / "dcwm.json").unlink()
        os.mkfifo(path / "meta" / "dcwm.json")

    case("dcwm_json_a_fifo", fifo_info)
    case("no_dcwm_json", lambda p: (p / "meta" / "dcwm.json").unlink())

    from dcwm_pipeline.data import LeRobotWriter

    with_cams = write_base(LeRobotWriter, root / "base_with_camera.lerobot", METADATA)
    cases.append(Case("lerobot/base_with_camera", "lerobot", with_cams))

    def frames(value: dict[str, Any]) -> Callable[[Path], None]:
        def edit(path: Path) -> None:
            import pyarrow as pa
            import pyarrow.parquet as pq

            for file in (path / "data").glob("*/*.parquet"):
                table = pq.read_table(file)
                i = table.schema.get_field_index(f"observation.images.{CAMERA}")
                column = pa.array([value] * table.num_rows, type=table.schema.field(i).type)
                pq.write_table(table.set_column(i, table.schema.field(i), column), file)

        return edit

    base = with_cams  # `case` copies `base`: the frame cases below start from the dataset with a camera
    case("decompression_bomb", frames({"bytes": bomb_png(), "path": None}))
    case("frames_named_by_path", frames({"bytes": None, "path": "/etc/hostname"}))
    return cases


# ------------------------------------------------------------------------------------------------ other paths


def _path_cases(root: Path, hdf5: Path) -> list[Case]:
    cases = []
    fifo = root / "fifo.hdf5"
    os.mkfifo(fifo)
    cases.append(Case("path/fifo_named_hdf5", "path", fifo))
    fifo2 = root / "fifo.mcap"
    os.mkfifo(fifo2)
    cases.append(Case("path/fifo_named_mcap", "path", fifo2))
    (root / "empty.hdf5").write_bytes(b"")
    cases.append(Case("path/empty_file", "path", root / "empty.hdf5"))
    (root / "text.hdf5").write_text("hello")
    cases.append(Case("path/text_file", "path", root / "text.hdf5"))
    (root / "dir.hdf5").mkdir()
    cases.append(Case("path/folder_named_hdf5", "path", root / "dir.hdf5"))
    (root / "link.hdf5").symlink_to(root / "nowhere.hdf5")
    cases.append(Case("path/dangling_symlink", "path", root / "link.hdf5"))
    cases.append(Case("path/dev_zero", "path", Path("/dev/zero")))
    (root / "magic_only.hdf5").write_bytes(b"\x89HDF\r\n\x1a\n")
    cases.append(Case("path/hdf5_magic_only", "path", root / "magic_only.hdf5"))
    (root / "magic_only.mcap").write_bytes(b"\x89MCAP0\r\n")
    cases.append(Case("path/mcap_magic_only", "path", root / "magic_only.mcap"))
    (root / "zeros.mcap").write_bytes(b"\x89MCAP0\r\n" + bytes(1 << 20))
    cases.append(Case("path/mcap_megabyte_of_zeros", "path", root / "zeros.mcap"))
    return cases


# ------------------------------------------------------------------------------------------------ checkpoints


def make_checkpoint(run: Path) -> Path:
    """A real, small checkpoint (tiny preset, with a replay buffer) from the real writer."""
    from dcwm_pipeline.agent import DCWMAgent
    from dcwm_pipeline.agent.checkpoint import save_checkpoint
    from dcwm_pipeline.agent.config import load_agent_config
    from dcwm_pipeline.data.replay import ReplayBuffer

    cfg = load_agent_config("tiny", {}, recipe="paper")
    agent = DCWMAgent(OBS, ACT, cfg, "cpu", seed=0)
    buffer = ReplayBuffer(OBS, ACT, cfg.horizon, cfg.n_step, cfg.gamma)
    for s in range(2):
        rng = np.random.default_rng(s)
        n = 24
        trunc = np.zeros(n, bool)
        trunc[-1] = True
        buffer.add(
            Episode(
                rng.normal(size=(n + 1, OBS)).astype(np.float32),
                rng.uniform(-1, 1, (n, ACT)).astype(np.float32),
                rng.normal(size=n).astype(np.float32),
                np.zeros(n, bool),
                trunc,
                np.zeros(n, bool),
            )
        )
    for _ in range(2):  # so that the optimisers hold state (moments) that a checkpoint must restore
        agent.update(buffer.sample(cfg.batch_size, np.random.default_rng(0)))
    replay = {
        "obs": np.zeros((T + 1, OBS), np.float32),
        "act": np.zeros((T, ACT), np.float32),
        "rew": np.zeros(T, np.float32),
        "term": np.zeros(T, bool),
        "lengths": np.array([T], np.int64),
    }
    rng = np.random.default_rng(0)
    extra = {
        "numpy_rng": rng.bit_generator.state,
        "env_steps": 12,
        "episode": 1,
        "next_eval": 100,
        "next_checkpoint": 100,
        "stats_set": True,
    }
    return save_checkpoint(run, 12, agent, "mw/reach-v3", [], extra=extra, replay=replay)


def _checkpoint_cases(base_run: Path, root: Path) -> list[Case]:
    import yaml
    from safetensors.numpy import load_file, save_file

    cases: list[Case] = []

    def case(name: str, edit: Callable[[Path], None]) -> None:
        run = root / name
        shutil.copytree(base_run, run, symlinks=True)
        edit(run / "checkpoints" / "12")
        cases.append(Case(f"checkpoint/{name}", "checkpoint", run))

    def config(change: Callable[[dict], Any]) -> Callable[[Path], None]:
        def edit(ckpt: Path) -> None:
            f = ckpt / "config.yaml"
            f.write_text(yaml.safe_dump(change(yaml.safe_load(f.read_text()))))

        return edit

    def agent_key(key: str, value: Any) -> Callable[[Path], None]:
        return config(lambda c: _swap(c, "agent", _swap(c["agent"], key, value)))

    case("config_invalid_yaml", lambda c: (c / "config.yaml").write_text("agent: [unclosed\n  - : :\n"))
    case(
        "config_python_tag",
        lambda c: (c / "config.yaml").write_text("agent: !!python/object/apply:os.system ['echo pwned']\n"),
    )
    case("config_not_utf8", lambda c: (c / "config.yaml").write_bytes(b"\xff\xfe\x80agent: 1"))
    case("config_a_list", lambda c: (c / "config.yaml").write_text("- 1\n- 2\n"))
    case("config_agent_a_string", config(lambda c: _swap(c, "agent", "big")))
    for key, value in [
        ("latent_dim", 10**12),
        ("latent_dim", 0),
        ("mlp_dim", -3),
        ("batch_size", 10**10),
        ("fsq_levels", 5),
        ("fsq_levels", [1, 1]),
        ("fsq_levels", ["a"]),
        ("gamma", 5.0),
        ("lr_wm", -1.0),
        ("lr_wm", float("nan")),
        ("enc_dim", 0),
        ("num_q", 10**9),
        ("horizon", 10**9),
        ("num_samples", 10**9),
        ("tau", "fast"),
        ("unknown_key", 1),
    ]:
        case(f"agent_{key}_{str(value)[:8]}", agent_key(key, value))

    def state(change: Callable[[dict], Any]) -> Callable[[Path], None]:
        def edit(ckpt: Path) -> None:
            f = ckpt / "state.json"
            f.write_text(json.dumps(change(json.loads(f.read_text()))))

        return edit

    case("state_not_json", lambda c: (c / "state.json").write_text("{"))
    case("state_a_list", state(lambda s: [s]))
    case("state_step_a_string", state(lambda s: _swap(s, "step", "last")))
    case("state_obs_dim_huge", state(lambda s: _swap(s, "obs_dim", 10**12)))
    case("state_obs_dim_wrong", state(lambda s: _swap(s, "obs_dim", OBS + 1)))
    case("state_env_id_a_list", state(lambda s: _swap(s, "env_id", ["mw"])))
    case(
        "state_no_numpy_rng",
        state(lambda s: _swap(s, "extra", {k: v for k, v in s["extra"].items() if k != "numpy_rng"})),
    )
    case("state_numpy_rng_garbage", state(lambda s: _swap(s, "extra", _swap(s["extra"], "numpy_rng", "xyz"))))
    case(
        "state_numpy_rng_wrong_dict",
        state(lambda s: _swap(s, "extra", _swap(s["extra"], "numpy_rng", {"bit_generator": "PCG64"}))),
    )
    case("state_extra_a_list", state(lambda s: _swap(s, "extra", [1])))
    case("state_optimizers_garbage", state(lambda s: _swap(s, "optimizers", {"wm": "x"})))
    case(
        "state_optimizer_groups_garbage",
        state(lambda s: _swap(s, "optimizers", _swap(s["optimizers"], "wm", {"param_groups": 5, "state": {}}))),
    )
    case(
        "state_optimizer_state_garbage",
        state(
            lambda s: _swap(
                s,
                "optimizers",
                _swap(
                    s["optimizers"],
                    "critic",
                    {
                        "param_groups": s["optimizers"]["critic"]["param_groups"],
                        "state": {"0": {"step": "tensor", "exp_avg": [1]}},
                    },
                ),
            )
        ),
    )
    case("state_datasets_a_string", state(lambda s: _swap(s, "datasets", "d")))
    case("state_updates_a_string", state(lambda s: _swap(s, "updates", "many")))
    case("state_counters_strings", state(lambda s: _swap(s, "extra", _swap(s["extra"], "env_steps", "x"))))

    def tensors(file: str, change: Callable[[dict], dict]) -> Callable[[Path], None]:
        def edit(ckpt: Path) -> None:
            f = ckpt / file
            save_file(change(load_file(str(f))), str(f))

        return edit

    def nan_first(d: dict) -> dict:
        k = next(k for k, v in d.items() if v.dtype.kind == "f" and v.size)
        v = d[k].copy()
        v.flat[0] = np.nan
        return {**d, k: v}

    case("weights_nan", tensors("model.safetensors", nan_first))
    case(
        "weights_inf",
        tensors(
            "model.safetensors",
            lambda d: {k: (np.full_like(v, np.inf) if v.dtype.kind == "f" else v) for k, v in d.items()},
        ),
    )
    case("weights_missing_tensor", tensors("model.safetensors", lambda d: dict(list(d.items())[1:])))
    case(
        "weights_wrong_shape",
        tensors("model.safetensors", lambda d: {**d, next(iter(d)): np.zeros((7, 7), np.float32)}),
    )
    case("weights_cut", lambda c: (c / "model.safetensors").write_bytes((c / "model.safetensors").read_bytes()[:200]))
    case("weights_garbage", lambda c: (c / "model.safetensors").write_bytes(b"\xff" * 64))
    case("weights_header_huge", lambda c: (c / "model.safetensors").write_bytes((2**62).to_bytes(8, "little") + b"{}"))
    case("optim_garbage", lambda c: (c / "optim.safetensors").write_bytes(b"garbage"))
    case("optim_generator_wrong", tensors("optim.safetensors", lambda d: {**d, "rng/generator": np.zeros(3, np.uint8)}))
    case(
        "optim_missing_tensor",
        tensors("optim.safetensors", lambda d: {k: v for k, v in d.items() if not k.startswith("wm/")}),
    )
    case(
        "optim_nan",
        tensors(
            "optim.safetensors",
            lambda d: {k: (np.full_like(v, np.nan) if v.dtype.kind == "f" else v) for k, v in d.items()},
        ),
    )
    case("replay_garbage", lambda c: (c / "replay.safetensors").write_bytes(b"\x00" * 100))
    case("replay_lengths_huge", tensors("replay.safetensors", lambda d: {**d, "lengths": np.array([10**12], np.int64)}))
    case("replay_missing_key", tensors("replay.safetensors", lambda d: {k: v for k, v in d.items() if k != "act"}))
    case(
        "replay_wrong_dims",
        tensors("replay.safetensors", lambda d: {**d, "obs": np.zeros((T + 1, OBS + 2), np.float32)}),
    )
    case("replay_nan", tensors("replay.safetensors", lambda d: {**d, "obs": np.full((T + 1, OBS), np.nan, np.float32)}))

    def fifo(name: str) -> Callable[[Path], None]:
        def edit(ckpt: Path) -> None:
            (ckpt / name).unlink()
            os.mkfifo(ckpt / name)

        return edit

    case("state_a_fifo", fifo("state.json"))
    case("config_a_fifo", fifo("config.yaml"))
    case("weights_a_fifo", fifo("model.safetensors"))
    return cases


# ------------------------------------------------------------------------------------------------ config values

AGENT_SET = [
    "mlp_dim=-3",
    "lr_wm=-1",
    "lr_ac=.nan",
    "lr_wm=.inf",
    "batch_size=10000000000",
    "latent_dim=1000000000000",
    "fsq_levels=5",
    "fsq_levels=[1]",
    "fsq_levels=[2.5, 3]",
    "fsq_levels=[]",
    "fsq_levels=hello",
    "fsq_levels={a: 1}",
    "gamma=[",
    "gamma=5",
    "gamma=0",
    "gamma=.nan",
    "rho=-1",
    "tau=7",
    "enc_dim=0",
    "num_q=1000000000",
    "horizon=0",
    "mppi_horizon=100000000",
    "num_samples=0",
    "num_elites=0",
    "iterations=100000000",
    "grad_clip=-1",
    "temperature=0",
    "min_std=-1",
    "max_std=.nan",
    "explore_episodes=-5",
    "actor_update_freq=0",
    "n_step=0",
    "latent_dim=!!python/object/apply:os.system [ls]",
    "latent_dim=[1, 2]",
    "latent_dim={x: 1}",
    "latent_dim=1e30",
    "obs_norm=maybe",
    "encoding=3",
    "reward_scale=.nan",
    "policy_noise=-1",
    "bc_alpha=.inf",
    "mppi_trust_radius=-1",
    "=5",
    "nokey",
]
FLAGS = [  # (command, values given to its config as flags would give them)
    ("pretrain", {"checkpoint_every": 0}),
    ("pretrain", {"log_every": 0}),
    ("pretrain", {"eval_every": -1}),
    ("pretrain", {"seed": -1}),
    ("pretrain", {"seed": 2**64}),
    ("pretrain", {"seed": 10**30}),
    ("pretrain", {"steps": 0}),
    ("pretrain", {"steps": 10**15}),
    ("finetune", {"updates_per_step": 0}),
    ("finetune", {"eval_episodes": 0}),
    ("finetune", {"checkpoint_every": 0}),
    ("finetune", {"eval_every": 0}),
    ("finetune", {"offline_ratio": float("nan")}),
    ("finetune", {"offline_ratio": 2.0}),
    ("finetune", {"seed": -1}),
    ("finetune", {"seed": 2**32}),
    ("finetune", {"steps": 0}),
    ("finetune", {"seed_episodes": -1}),
    ("finetune", {"updates_per_step": 10**9}),
    ("collect", {"noise": float("nan")}),
    ("collect", {"noise": -0.1}),
    ("collect", {"noise": float("inf")}),
    ("collect", {"epsilon": 2.0}),
    ("collect", {"seed": -1}),
    ("collect", {"seed": 2**64}),
    ("collect", {"episodes": 0}),
    ("collect", {"episodes": 10**12}),
    ("collect", {"image_size": 100_000}),
    ("evaluate", {"video_size": 100_000}),
    ("evaluate", {"video_size": 0}),
    ("evaluate", {"seed": -1}),
    ("evaluate", {"episodes": 0}),
    ("evaluate", {"videos": -1}),
    ("env", {"max_env_steps": 10**9}),
    ("env", {"max_env_steps": 0}),
    ("env", {"action_repeat": 0}),
    ("env", {"action_repeat": "two"}),
]


def _config_cases() -> list[Case]:
    cases = [Case(f"agent_set/{value}", "agent_set", values={"set": value}) for value in AGENT_SET]
    cases += [
        Case(f"flags/{cmd}/{next(iter(v))}={next(iter(v.values()))}", "flags", values={"command": cmd, **v})
        for cmd, v in FLAGS
    ]
    return cases


# ------------------------------------------------------------------------------------------------ the corpus


def build_corpus(root: Path) -> list[Case]:
    """Every case, written under `root/cases` (bases under `root/base`)."""
    from dcwm_pipeline.data import LeRobotWriter

    rng = np.random.default_rng(SEED)
    base, cases_dir = root / "base", root / "cases"
    for folder in (base, cases_dir):
        folder.mkdir(parents=True, exist_ok=True)
    hdf5 = write_base(HDF5Writer, base / "base.hdf5")
    mcap = write_base(MCAPWriter, base / "base.mcap", PLAIN)
    lerobot = write_base(LeRobotWriter, base / "base.lerobot", PLAIN)
    run = base / "run"
    make_checkpoint(run)
    cases = [Case("hdf5/base", "hdf5", hdf5), Case("mcap/base", "mcap", mcap), Case("lerobot/base", "lerobot", lerobot)]
    for sub, builder, src in (
        ("hdf5", _hdf5_cases, hdf5),
        ("mcap", _mcap_cases, mcap),
        ("lerobot", _lerobot_cases, lerobot),
    ):
        folder = cases_dir / sub
        folder.mkdir()
        cases += builder(src, folder, rng)
    (cases_dir / "hdf5_bytes").mkdir()
    cases += _byte_cases("hdf5", hdf5.read_bytes(), cases_dir / "hdf5_bytes", rng)
    (cases_dir / "paths").mkdir()
    cases += _path_cases(cases_dir / "paths", hdf5)
    (cases_dir / "checkpoints").mkdir()
    cases += [Case("checkpoint/base", "checkpoint", run)] + _checkpoint_cases(run, cases_dir / "checkpoints")
    cases += _config_cases()
    return cases


# ------------------------------------------------------------------------------------------------ measuring


def main(root: Path) -> int:
    from hostile_readers import Failure, readers_for, run_case

    os.environ.setdefault("OMP_NUM_THREADS", "1")
    if root.exists():
        shutil.rmtree(root)
    t0 = time.perf_counter()
    cases = build_corpus(root)
    built = time.perf_counter() - t0
    failures: list[Failure] = []
    failed_cases = set()
    seconds: dict[str, float] = {}
    for case in cases:
        t = time.perf_counter()
        try:
            found = run_case(case, root)
        except Exception:  # the harness itself (e.g. a config API that does not exist yet)
            found = [Failure(case.name, "harness", traceback.format_exc().splitlines()[-1])]
        seconds[case.kind] = seconds.get(case.kind, 0.0) + time.perf_counter() - t
        failures += found
        if found:
            failed_cases.add(case.name)
    for f in failures:
        print(f"FAIL {f.case} [{f.reader}]: {f.what}")
    runs = sum(len(readers_for(c, root / "out" / "x")) for c in cases)
    print(
        f"{len(cases)} cases, {runs} reader runs: {len(failed_cases)} cases fail ({len(failures)} runs); built in "
        f"{built:.1f} s, total {time.perf_counter() - t0:.1f} s; "
        + ", ".join(f"{k} {v:.1f} s" for k, v in seconds.items())
    )
    return 1 if failures else 0


if __name__ == "__main__":
    sys.exit(main(Path(sys.argv[1] if len(sys.argv) > 1 else "/tmp/hostile_corpus")))
