"""LeRobot v3.0 datasets written through lerobot itself: lossless round trips, lerobot's own loader, damage."""

import json
import shutil

import numpy as np
import pytest
from conftest import METADATA, assert_same_episode, assert_user_error, invoke, make_episode

from dcwm_pipeline.data import LeRobotWriter, open_dataset
from dcwm_pipeline.data.convert import convert_dataset
from dcwm_pipeline.errors import DcwmError

pytestmark = pytest.mark.usefixtures("isolated_hf_caches")  # LeRobot reads build Arrow caches: keep them in tmp


@pytest.fixture(scope="module")
def lerobot_dataset(small_datasets, tmp_path_factory):
    """The 3-episode HDF5 fixture converted to a LeRobot folder once for this module."""
    out = tmp_path_factory.mktemp("lerobot") / "reach.lerobot"
    convert_dataset(small_datasets["hdf5"], "lerobot", out)
    return out


@pytest.mark.parametrize("fmt", ["hdf5", "mcap"])
def test_format_to_lerobot_and_back_gives_equal_arrays_and_metadata(small_datasets, tmp_path, fmt):
    src = small_datasets[fmt]
    convert_dataset(src, "lerobot", tmp_path / "mid.lerobot")
    convert_dataset(tmp_path / "mid.lerobot", fmt, tmp_path / f"back.{fmt}")
    with (
        open_dataset(src) as a,
        open_dataset(tmp_path / "mid.lerobot") as m,
        open_dataset(tmp_path / f"back.{fmt}") as b,
    ):
        assert type(a) is type(b) and b.complete
        assert a.metadata == m.metadata == b.metadata
        assert a.config_text == m.config_text == b.config_text
        assert len(a) == len(m) == len(b) == 3
        for i in range(3):
            assert_same_episode(a.episode(i), m.episode(i))
            assert_same_episode(a.episode(i), b.episode(i))


def test_lerobot_dataset_loads_in_lerobots_own_loader(lerobot_dataset, small_datasets):
    from lerobot.datasets.lerobot_dataset import CODEBASE_VERSION, LeRobotDataset

    from dcwm_pipeline.data.hub import VERSION_TAG

    assert VERSION_TAG == CODEBASE_VERSION == "v3.0"
    info = json.loads((lerobot_dataset / "meta/info.json").read_text())
    assert info["codebase_version"] == "v3.0" and info["fps"] == 40 and info["total_episodes"] == 3
    assert info["features"]["observation.images.corner2"]["dtype"] == "image"  # PNG in parquet: lossless
    ds = LeRobotDataset("local/reach", root=lerobot_dataset, video_backend="pyav")
    assert ds.num_episodes == 3 and len(ds) == 303  # T+1 frames per episode: the final observation is kept
    with open_dataset(small_datasets["hdf5"]) as h:
        ep = h.episode(1)
    start = int(ds.meta.episodes[1]["dataset_from_index"])
    first, last_step, final = ds[start], ds[start + 99], ds[start + 100]
    np.testing.assert_array_equal(first["observation.state"].numpy(), ep.observations[0])
    np.testing.assert_array_equal(first["action"].numpy(), ep.actions[0])
    assert first["next.reward"].item() == pytest.approx(float(ep.rewards[0]))
    assert first["task"] == "mw/reach-v3" and first["episode_index"].item() == 1
    image = first["observation.images.corner2"]  # lerobot's CHW float in [0, 1]
    assert tuple(image.shape) == (3, 32, 32)
    np.testing.assert_array_equal(
        (image.numpy() * 255).round().astype(np.uint8).transpose(1, 2, 0), ep.images["corner2"][0]
    )
    assert (
        last_step["next.done"].item()
        and last_step["next.truncated"].item()
        and not last_step["final_observation"].item()
    )
    assert final["final_observation"].item() and not final["next.done"].item()
    np.testing.assert_array_equal(final["observation.state"].numpy(), ep.observations[-1])
    np.testing.assert_array_equal(final["action"].numpy(), np.zeros(4, np.float32))


def test_writer_builds_in_partial_folder_and_refuses_existing(tmp_path):
    path = tmp_path / "d.lerobot"
    writer = LeRobotWriter(path, METADATA)
    writer.write(make_episode(seed=0))
    assert not path.exists() and (tmp_path / "d.lerobot.partial").is_dir()  # nothing under the final name yet
    writer.close()
    assert path.is_dir() and not (tmp_path / "d.lerobot.partial").exists()
    assert not (path / "images").exists()
    with open_dataset(path) as reader:
        assert len(reader) == 1 and reader.complete
        assert_same_episode(reader.episode(0), make_episode(seed=0))
    with pytest.raises(DcwmError, match="already exists"):
        LeRobotWriter(path, METADATA)
    with LeRobotWriter(path, METADATA, overwrite=True) as writer:
        writer.write(make_episode(seed=1))
        writer.write(make_episode(seed=2))
    with open_dataset(path) as reader:
        assert [reader.episode(i).info["seed"] for i in range(len(reader))] == [1, 2]


def test_writer_refuses_bad_episodes_before_lerobot_sees_them(tmp_path):
    with LeRobotWriter(tmp_path / "d.lerobot", METADATA) as writer:
        bad = make_episode()
        bad.actions[1, 0] = np.inf
        with pytest.raises(DcwmError, match="non-finite"):
            writer.write(bad)
        with pytest.raises(DcwmError, match="observation size"):
            writer.write(make_episode(obs_dim=4))
        writer.write(make_episode())
    with open_dataset(tmp_path / "d.lerobot") as reader:
        assert len(reader) == 1


def test_damaged_lerobot_folders_are_one_line_errors(lerobot_dataset, tmp_path):
    def damaged(name, damage):
        folder = tmp_path / name
        shutil.copytree(lerobot_dataset, folder)
        damage(folder)
        return folder

    cases = {
        "no-info": (lambda f: (f / "meta/info.json").unlink(), "meta/info.json is missing"),
        "bad-info": (lambda f: (f / "meta/info.json").write_text("{"), "not valid JSON"),
        "old-version": (
            lambda f: (f / "meta/info.json").write_text(json.dumps({"codebase_version": "v2.1"})),
            "LeRobot v2.1; dcwm reads LeRobot v3.0",
        ),
        "cut-parquet": (lambda f: _cut(f / "data/chunk-000/file-000.parquet"), "not a finished parquet file"),
        "no-data": (lambda f: shutil.rmtree(f / "data"), "no parquet files in data/"),
        "foreign": (lambda f: (f / "meta/dcwm.json").unlink(), "not one dcwm wrote"),
    }
    for name, (damage, message) in cases.items():
        with pytest.raises(DcwmError, match=message) as info:
            open_dataset(damaged(name, damage))
        assert "\n" not in str(info.value)
    (tmp_path / "plain").mkdir()
    with pytest.raises(DcwmError, match="not a LeRobot dataset"):
        open_dataset(tmp_path / "plain")


def test_unfinalized_lerobot_dataset_is_refused_in_one_line(tmp_path):
    """A copy taken before finalize() (what a kill leaves) has parquet files without their footer."""
    with LeRobotWriter(tmp_path / "running.lerobot", METADATA) as writer:
        writer.write(make_episode())
        shutil.copytree(tmp_path / "running.lerobot.partial", tmp_path / "killed")
    with pytest.raises(DcwmError, match="not a finished parquet file") as info:
        open_dataset(tmp_path / "killed")
    assert "never called finalize()" in str(info.value)
    for command in ("inspect", "validate"):
        assert_user_error(invoke("datasets", command, str(tmp_path / "killed")), "not a finished parquet file")
    shutil.rmtree(tmp_path / "killed/meta")
    assert_user_error(invoke("datasets", "validate", str(tmp_path / "killed")), "meta/info.json is missing")


def _cut(path):
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])
