"""Minari as a dcwm format, checked through the `minari` package itself: it reads ours bit for bit, we read
one it wrote, and pretrain trains on ours. Round trips with the other formats are in test_convert."""

from __future__ import annotations

import minari  # a dependency (pyproject): an install without it fails here rather than skipping
import numpy as np
import pytest
from conftest import assert_user_error, invoke

from dcwm_pipeline.collect import CollectConfig, collect
from dcwm_pipeline.data import open_dataset
from dcwm_pipeline.errors import DcwmError


def same_bits(a, b) -> bool:
    a, b = np.asarray(a), np.asarray(b)
    return a.dtype == b.dtype and a.shape == b.shape and a.tobytes() == b.tobytes()


@pytest.fixture(scope="module")
def collected(tmp_path_factory):
    """2 noisy scripted episodes of reach with one 32 px camera, written by `collect` as HDF5 and Minari."""
    out = tmp_path_factory.mktemp("minari")
    result = collect(
        CollectConfig(
            task="mw/reach-v3",
            policy="scripted",
            episodes=2,
            seed=3,
            epsilon=0.1,
            formats=("hdf5", "minari"),
            out=str(out),
            name="reach",
            cameras=("corner2",),
            image_size=32,
            env={"max_env_steps": 40},
        )
    )
    hdf5, folder = result.paths
    assert (
        folder.name == "reach-v0"
        and (folder / "data" / "main_data.hdf5").is_file()
        and (folder / "data" / "metadata.json").is_file()
    )
    return hdf5, folder


def test_minari_load_dataset_reads_ours_bit_for_bit(collected, monkeypatch):
    hdf5, folder = collected
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(folder.parent))  # Minari's own way to find a dataset root
    dataset = minari.load_dataset("reach-v0")
    assert (
        dataset.total_episodes == 2
        and dataset.env_spec.id == "mw/reach-v3"
        and dataset.env_spec.max_episode_steps == 20
    )
    assert dataset.observation_space["state"].shape == (39,) and dataset.observation_space["images"][
        "corner2"
    ].shape == (32, 32, 3)
    assert dataset.action_space.shape == (4,) and float(dataset.action_space.low[0]) == -1.0
    with open_dataset(hdf5) as ref:
        theirs = list(dataset.iterate_episodes())
        assert dataset.total_steps == sum(ref.episode(i).length for i in range(2))
        for i, episode in enumerate(theirs):
            ours = ref.episode(i)
            assert same_bits(episode.observations["state"], ours.observations)
            assert same_bits(episode.observations["images"]["corner2"], ours.images["corner2"])
            for name in ("actions", "rewards", "terminations", "truncations"):
                assert same_bits(getattr(episode, name), getattr(ours, name)), name
            assert same_bits(episode.infos["success"][1:], ours.success) and not episode.infos["success"][0]
        assert dataset.storage.metadata["dcwm"]["metadata"]["env_id"] == "mw/reach-v3"


@pytest.mark.filterwarnings("ignore::UserWarning")  # Minari asks for an email, a description and an env spec
def test_we_read_a_dataset_minari_wrote(tmp_path, monkeypatch):
    from gymnasium import spaces
    from minari.data_collector import EpisodeBuffer

    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path))
    rng = np.random.default_rng(0)
    buffers = []
    for i, T in enumerate((5, 7)):
        trunc = np.zeros(T, bool)
        trunc[-1] = True
        buffers.append(
            EpisodeBuffer(
                id=i,
                seed=i,
                observations=rng.normal(size=(T + 1, 6)).astype(np.float32),
                actions=rng.uniform(-1, 1, (T, 2)).astype(np.float32),
                rewards=rng.normal(size=T),
                terminations=np.zeros(T, bool),
                truncations=trunc,
            )
        )
    minari.create_dataset_from_buffers(
        "foreign-v0",
        buffers,
        observation_space=spaces.Box(-np.inf, np.inf, (6,), np.float32),
        action_space=spaces.Box(-1, 1, (2,), np.float32),
        algorithm_name="random",
        author="dcwm tests",
        code_permalink="tests/test_minari.py",
    )
    with open_dataset(tmp_path / "foreign-v0") as reader:
        assert len(reader) == 2 and (reader.metadata.obs_dim, reader.metadata.act_dim) == (6, 2)
        assert reader.metadata.env_id == "foreign-v0" and reader.metadata.policy == {"policy": "random"}
        for buffer, episode in zip(buffers, reader):
            assert same_bits(episode.observations, buffer.observations) and same_bits(episode.actions, buffer.actions)
            # dcwm keeps rewards float32
            np.testing.assert_array_equal(episode.rewards, buffer.rewards.astype(np.float32))
            assert same_bits(episode.truncations, buffer.truncations) and not episode.success.any()
            assert episode.problems(6, 2) == []


def test_pretrain_reads_a_minari_dataset(collected, tmp_path):
    _hdf5, folder = collected
    result = invoke(
        "pretrain",
        "--dataset",
        folder,
        "--preset",
        "tiny",
        "--recipe",
        "paper",
        "--steps",
        3,
        "--eval-every",
        3,
        "--log-every",
        3,
        "--device",
        "cpu",
        "--out",
        tmp_path / "run",
    )
    assert result.returncode == 0, result.stderr
    assert (tmp_path / "run" / "checkpoints" / "last" / "model.safetensors").exists()


def test_a_minari_folder_is_named_by_a_dataset_id(collected, tmp_path):
    from dcwm_pipeline.data.convert import convert_dataset

    hdf5, _folder = collected
    with pytest.raises(DcwmError, match=r"named by its dataset id, <name>-v<version>"):
        convert_dataset(hdf5, "minari", tmp_path / "reach.minari")
    assert list(tmp_path.iterdir()) == []


def test_a_truncated_minari_file_is_one_line_not_a_traceback(collected, tmp_path):
    """Minari opens main_data.hdf5 only when an episode is read: a cut file is a one-line error there too."""
    import shutil

    _hdf5, folder = collected
    damaged = tmp_path / folder.name
    shutil.copytree(folder, damaged)
    data = damaged / "data" / "main_data.hdf5"
    data.write_bytes(data.read_bytes()[: data.stat().st_size // 3])
    assert_user_error(invoke("datasets", "validate", damaged), "corrupt or truncated Minari file")
    assert_user_error(
        invoke("pretrain", "--dataset", damaged, "--preset", "tiny", "--steps", 2, "--out", tmp_path / "run"),
        "corrupt or truncated Minari file",
    )
