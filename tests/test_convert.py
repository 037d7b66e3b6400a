"""Conversion between every pair of formats, atomic outputs, merge and stats, as library and as CLI."""

import json
import shutil
from pathlib import Path

import h5py
import numpy as np
import pytest
from conftest import assert_same_episode, assert_user_error, invoke

from dcwm_pipeline.collect import CollectConfig, collect
from dcwm_pipeline.data import open_dataset
from dcwm_pipeline.data.convert import convert_dataset
from dcwm_pipeline.data.merge import merge_datasets
from dcwm_pipeline.data.stats import dataset_stats
from dcwm_pipeline.errors import DcwmError

pytestmark = pytest.mark.usefixtures("isolated_hf_caches")  # LeRobot reads build Arrow caches: keep them in tmp

FORMATS = ["hdf5", "mcap", "lerobot", "minari"]
OUT_NAME = {"hdf5": "out.hdf5", "mcap": "out.mcap", "lerobot": "out.lerobot", "minari": "out-v0"}


@pytest.fixture(scope="module")
def sources(small_datasets, tmp_path_factory):
    """The fixture dataset in all four formats."""
    folder = tmp_path_factory.mktemp("sources")
    lerobot = convert_dataset(small_datasets["hdf5"], "lerobot", folder / "reach.lerobot").path
    minari = convert_dataset(small_datasets["hdf5"], "minari", folder / "reach-v0").path
    return {**small_datasets, "lerobot": lerobot, "minari": minari}


@pytest.mark.parametrize("src", FORMATS)
@pytest.mark.parametrize("dst", FORMATS)
def test_every_conversion_keeps_arrays_images_metadata_and_info(sources, tmp_path, src, dst):
    result = convert_dataset(sources[src], dst, tmp_path / OUT_NAME[dst])
    assert result.episodes == 3 and result.steps == 300
    with open_dataset(sources[src]) as a, open_dataset(result.path) as b:
        assert a.metadata == b.metadata and a.config_text == b.config_text and b.complete
        for i in range(3):
            assert_same_episode(a.episode(i), b.episode(i))


def test_conversion_refuses_existing_output_and_replaces_it_only_when_complete(sources, tmp_path):
    out = tmp_path / "out.mcap"
    convert_dataset(sources["hdf5"], "mcap", out)
    before = out.read_bytes()
    with pytest.raises(DcwmError, match="already exists; pass --overwrite"):
        convert_dataset(sources["hdf5"], "mcap", out)
    bad = tmp_path / "bad.hdf5"  # a source whose last episode a writer will refuse half-way through the conversion
    shutil.copy(sources["hdf5"], bad)
    with h5py.File(bad, "r+") as f:
        f["episode_2/observations"][5, 0] = np.nan
        del f["episode_2"].attrs["sha256"]  # as in a file from before the digests, so the writer is the one to refuse
    with pytest.raises(DcwmError, match="episode 2: observations has 1 non-finite"):
        convert_dataset(bad, "mcap", out, overwrite=True)
    assert out.read_bytes() == before  # the old output survives a failed overwrite
    assert sorted(p.name for p in tmp_path.iterdir()) == ["bad.hdf5", "out.mcap"]  # no partial output left
    with pytest.raises(DcwmError, match="episode 2"):
        convert_dataset(bad, "lerobot", tmp_path / "x.lerobot")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["bad.hdf5", "out.mcap"]
    convert_dataset(sources["lerobot"], "mcap", out, overwrite=True)
    with open_dataset(out) as reader:
        assert len(reader) == 3
    with pytest.raises(DcwmError, match="is the source dataset"):
        convert_dataset(out, "mcap", out, overwrite=True)
    with pytest.raises(DcwmError, match="unknown format 'parquet'"):
        convert_dataset(out, "parquet", tmp_path / "p")


def test_merge_concatenates_episodes_and_refuses_other_environments(sources, tmp_path):
    result = merge_datasets([sources["hdf5"], sources["lerobot"]], tmp_path / "merged.mcap")
    assert result.format == "mcap" and result.episodes == 6 and result.steps == 600
    with open_dataset(sources["hdf5"]) as a, open_dataset(result.path) as m:
        assert m.metadata == a.metadata  # same policy and seed in both sources: metadata unchanged
        for i in range(6):
            assert_same_episode(a.episode(i % 3), m.episode(i))
        assert "merged:" in m.config_text and m.config_text.count("source:") == 2
    random = collect(
        CollectConfig(
            task="mw/reach-v3",
            policy="random",
            episodes=1,
            seed=100,
            out=str(tmp_path),
            cameras=("corner2",),
            image_size=32,
        )
    )
    mixed = merge_datasets([sources["mcap"], random.paths[0]], tmp_path / "mixed", fmt="lerobot")
    with open_dataset(mixed.path) as m:
        assert m.metadata.policy["policy"] == "mixed" and len(m.metadata.policy["sources"]) == 2
        assert m.metadata.seed is None and [m.episode(i).info["policy"] for i in range(4)] == ["scripted"] * 3 + [
            "random"
        ]
    other = collect(CollectConfig(task="mw/push-v3", policy="random", episodes=1, out=str(tmp_path)))
    with pytest.raises(DcwmError, match="env_id differs"):
        merge_datasets([sources["hdf5"], other.paths[0]], tmp_path / "no.hdf5")
    assert not (tmp_path / "no.hdf5").exists()
    with pytest.raises(DcwmError, match="at least two"):
        merge_datasets([sources["hdf5"]], tmp_path / "one.hdf5")


def test_stats_match_numpy_over_all_episodes(sources):
    with open_dataset(sources["lerobot"]) as reader:
        stats = dataset_stats(reader)
        episodes = [reader.episode(i) for i in range(len(reader))]
    obs = np.concatenate([e.observations for e in episodes]).astype(np.float64)
    f = stats.features["observations"]
    assert f["count"] == 303
    np.testing.assert_allclose(f["mean"], obs.mean(0), atol=1e-9)
    np.testing.assert_allclose(f["std"], obs.std(0), atol=1e-6)
    np.testing.assert_array_equal(f["min"], obs.min(0))
    rewards = np.concatenate([e.rewards for e in episodes])
    assert stats.features["rewards"]["max"] == [float(rewards.max())]
    pixels = np.concatenate([e.images["corner2"] for e in episodes]).reshape(-1, 3).astype(np.float64)
    np.testing.assert_allclose(stats.features["images/corner2"]["mean"], pixels.mean(0))
    assert stats.lengths == [100, 100, 100] and stats.success_any == [True] * 3
    assert stats.first_success == [int(np.argmax(e.success)) for e in episodes]


def test_cli_convert_stats_merge_and_collect_lerobot(sources, tmp_path):
    converted = invoke(
        "datasets", "convert", str(sources["mcap"]), "--to", "lerobot", "--out", str(tmp_path / "r.lerobot")
    )
    assert converted.returncode == 0, converted.stderr
    assert "converted 3 episodes (300 steps) to lerobot" in converted.stdout
    inspect = invoke("datasets", "inspect", str(tmp_path / "r.lerobot"))
    assert inspect.returncode == 0 and "lerobot (" in inspect.stdout and "images/corner2" in inspect.stdout
    assert_user_error(
        invoke("datasets", "convert", str(sources["mcap"]), "--to", "lerobot", "--out", str(tmp_path / "r.lerobot")),
        "already exists; pass --overwrite",
    )
    stats = invoke("datasets", "stats", str(tmp_path / "r.lerobot"), "--json")
    assert stats.returncode == 0, stats.stderr
    data = json.loads(stats.stdout)
    assert data["features"]["actions"]["count"] == 300 and len(data["features"]["observations"]["mean"]) == 39
    for png in data["plots"]:
        assert Path(png).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert [p.split("/")[-1] for p in data["plots"]] == ["episode_lengths.png", "success.png"]
    assert_user_error(invoke("datasets", "stats", str(tmp_path / "r.lerobot")), "already exists; pass --overwrite")
    merged = invoke(
        "datasets", "merge", str(sources["hdf5"]), str(tmp_path / "r.lerobot"), "--out", str(tmp_path / "m.hdf5")
    )
    assert merged.returncode == 0 and "6 episodes (600 steps)" in merged.stdout and "(hdf5," in merged.stdout
    collected = invoke(
        "collect",
        "--episodes",
        "1",
        "--format",
        "lerobot,hdf5",
        "--out",
        str(tmp_path / "c"),
        "--cameras",
        "corner2",
        "--image-size",
        "32",
    )
    assert collected.returncode == 0, collected.stderr
    folder = tmp_path / "c/reach-v3_scripted.lerobot"
    valid = invoke("datasets", "validate", str(folder))
    assert valid.returncode == 0 and "1 episodes, 100 steps" in valid.stdout
    with open_dataset(folder) as a, open_dataset(tmp_path / "c/reach-v3_scripted.hdf5") as b:
        assert a.metadata == b.metadata
        assert_same_episode(a.episode(0), b.episode(0))
    assert_user_error(invoke("datasets", "validate", str(tmp_path / "c")), "not a LeRobot dataset")
