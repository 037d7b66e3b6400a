"""Hostile input (issue 14): names are names, the Hub cache stays the cache, and damage is damage.

Each test crafts its files with h5py or plain bytes, as a hostile user or a bad disk would, and checks
what the reader, `validate`, `convert` and `collect` make of them.
"""

import dataclasses
import errno
import os

import h5py
import numpy as np
import pytest
from conftest import METADATA, assert_user_error, invoke, make_episode

from dcwm_pipeline import config
from dcwm_pipeline.collect import CollectConfig, collect
from dcwm_pipeline.data import HDF5Writer, MCAPWriter, hub, open_dataset
from dcwm_pipeline.data.convert import convert_dataset
from dcwm_pipeline.data.sources import load_datasets
from dcwm_pipeline.data.summary import validate
from dcwm_pipeline.errors import DcwmError

LONG = dataclasses.replace(METADATA, max_episode_steps=100)


def finished_file(path, episodes=4):
    """A finished dataset from the real writer: `episodes` episodes of 100 steps."""
    with HDF5Writer(path, LONG) as writer:
        for seed in range(episodes):
            writer.write(make_episode(T=100, seed=seed))
    return path


def files_under(folder):
    return sorted(str(p.relative_to(folder)) for p in folder.rglob("*"))


# ------------------------------------------------------------------------------- hf:// names and the cache


def test_hub_revisions_are_branch_tag_or_commit_names():
    for good in ("main", "v3.0", "refs/pr/1", "refs/convert/parquet", "0123456789abcdef0123456789abcdef01234567"):
        assert hub.parse_hub_path(f"hf://alice/reach@{good}") == ("alice/reach", good)
    for bad in ("../../x", "a/../b", "/abs", "a//b", "a/", ".hidden", "v1.", "a b", "a\\b", "x@{1}", "", "r" * 201):
        with pytest.raises(DcwmError, match="invalid revision"):
            hub.parse_hub_path(f"hf://alice/reach@{bad}")
    for bad in ("hf://a..b/c", "hf://a--b/c", "hf://a/b.git", "hf://-a/b", "hf://a/b.", "hf://a/" + "b" * 95):
        with pytest.raises(DcwmError, match="invalid Hub dataset name"):
            hub.parse_hub_path(bad)


def test_hf_paths_never_create_delete_or_read_outside_the_cache(tmp_path, monkeypatch):
    cache = tmp_path / "cache"
    monkeypatch.setenv("DCWM_CACHE", str(cache))
    monkeypatch.setenv("HF_ENDPOINT", "http://127.0.0.1:9")  # nothing may be asked of a Hub either
    elsewhere = tmp_path / "elsewhere"
    (elsewhere / "planted" / "meta").mkdir(parents=True)
    (elsewhere / "planted" / "meta" / "info.json").write_text("{}")  # what the cache check looks for
    (elsewhere / ".victim.partial").mkdir()
    (elsewhere / ".victim.partial" / "keep.txt").write_text("mine")
    before = files_under(tmp_path)
    up = "../" * 5  # from cache/hub/datasets/a/b to tmp_path
    for revision in (f"{up}elsewhere/planted", f"{up}elsewhere/victim", f"{up}made/here", str(elsewhere / "planted")):
        with pytest.raises(DcwmError, match="invalid revision"):
            open_dataset(f"hf://a/b@{revision}")
    assert files_under(tmp_path) == before  # nothing created, nothing deleted

    (cache / "hub" / "datasets" / "a" / "b").mkdir(parents=True)
    (cache / "hub" / "datasets" / "a" / "b" / "main").symlink_to(elsewhere / "planted")
    with pytest.raises(DcwmError, match="leads outside the cache"):
        open_dataset("hf://a/b")
    # one folder per revision
    assert hub.cache_entry("a/b", "refs/pr/1").parent == cache / "hub" / "datasets" / "a" / "b"


def test_cli_refuses_a_revision_that_is_a_path_in_one_line(tmp_path, monkeypatch):
    monkeypatch.setenv("DCWM_CACHE", str(tmp_path / "cache"))  # invoke() runs in this process: it sees the environment
    monkeypatch.setenv("HF_ENDPOINT", "http://127.0.0.1:9")
    assert_user_error(invoke("datasets", "inspect", "hf://a/b@../../../../../escaped"), "invalid revision")
    assert_user_error(
        invoke("datasets", "pull", "a/b", "--revision", "../x", "--out", tmp_path / "p"), "invalid revision"
    )
    assert files_under(tmp_path) == []


# ------------------------------------------------------------------------------- file and preset names


def test_collect_names_are_file_names_not_paths(tmp_path):
    out = tmp_path / "out"
    assert_user_error(
        invoke("collect", "--episodes", "1", "--name", "../escaped", "--out", out), "must be a plain file name"
    )
    assert_user_error(
        invoke("collect", "--episodes", "1", "--name", tmp_path / "absolute", "--out", out), "must be a plain file name"
    )
    for name in ("a/b", "..", "", "a\\b"):
        with pytest.raises(DcwmError, match="must be a plain file name"):
            collect(CollectConfig(episodes=1, name=name, out=str(out)))
    assert files_under(tmp_path) == []


def test_presets_are_names_under_configs_agent(tmp_path):
    assert config.config_file("preset", "tiny") == config.CONFIGS_DIR / "agent" / "tiny.yaml"
    (tmp_path / "evil.yaml").write_text("latent_dim: 1\n")
    relative = os.path.relpath(tmp_path / "evil", config.CONFIGS_DIR / "agent")
    for bad in (relative, str(tmp_path / "evil"), "../env/metaworld", "tiny/..", "", "nope", "ti ny"):
        with pytest.raises(DcwmError, match="unknown preset .*choose from paper, small, tiny"):
            config.config_file("preset", bad)


# ------------------------------------------------------------------------------- damaged HDF5


@pytest.mark.parametrize("fraction", [0.5, 0.75, 0.98])
def test_overwritten_blocks_of_a_finished_file_are_damage_not_an_unfinished_episode(tmp_path, fraction):
    path = finished_file(tmp_path / "d.hdf5")
    with open(path, "r+b") as fh:  # what a bad sector or a broken copy does
        fh.seek(int(path.stat().st_size * fraction))
        fh.write(np.random.default_rng(0).bytes(4096))
    result = invoke("datasets", "validate", path)
    assert result.returncode == 1, result.stdout + result.stderr
    assert "damaged" in result.stderr and "being written" not in result.stderr and "Traceback" not in result.stderr
    with pytest.raises(DcwmError, match="is damaged"):  # never converted with episodes left out
        convert_dataset(path, "mcap", tmp_path / "d.mcap")
    assert not (tmp_path / "d.mcap").exists()


def test_a_value_changed_on_disk_is_caught_by_the_episode_digest(tmp_path):
    path = finished_file(tmp_path / "d.hdf5")
    with h5py.File(path, "r") as f:  # flip one success flag in place: h5py itself reads the file fine
        success = f["episode_2/infos/success"]
        offset, flag = success.id.get_chunk_info(0).byte_offset, bool(success[0])
    with open(path, "r+b") as fh:
        fh.seek(offset)
        fh.write(b"\x00" if flag else b"\x01")
    result = invoke("datasets", "validate", path)
    assert result.returncode == 1 and "episode_2: the sha256 of infos/success differs" in result.stderr, result.stderr
    for read in (lambda: convert_dataset(path, "mcap", tmp_path / "d.mcap"), lambda: load_datasets([path])):
        with pytest.raises(DcwmError, match="episode_2: the sha256 of infos/success"):
            read()


def test_links_in_an_hdf5_file_are_never_followed(tmp_path):
    path = finished_file(tmp_path / "d.hdf5", episodes=3)
    outside = tmp_path / "outside.h5"
    with h5py.File(outside, "w") as f:
        f["obs"] = np.zeros((101, 3), np.float32)
    with h5py.File(path, "r+") as f:
        for name in ("episode_0", "episode_1", "episode_2"):  # as in a file from before the digests:
            f[name].attrs.pop("sha256", None)  # only the link check stands
        del f["episode_0/observations"]
        f["episode_0/observations"] = h5py.ExternalLink(str(outside), "/obs")
        del f["episode_1/actions"]
        f["episode_1/actions"] = h5py.SoftLink("/episode_2/actions")
        f["episode_3"] = h5py.ExternalLink(str(outside), "/")
    result = invoke("datasets", "validate", path)
    assert result.returncode == 1, result.stdout + result.stderr
    problems = result.stderr
    assert f"episode_0/observations is an external link to {outside}:/obs" in problems
    assert "episode_1/actions is a soft link to /episode_2/actions" in problems
    assert "episode_3 is an external link" in problems
    with pytest.raises(DcwmError, match="episode_3 is an external link"):
        open_dataset(path)


def test_files_without_digests_still_read_with_a_warning(tmp_path):
    path = finished_file(tmp_path / "old.hdf5", episodes=2)
    with h5py.File(path, "r+") as f:
        for name in ("episode_0", "episode_1"):
            del f[name].attrs["sha256"]
    with open_dataset(path) as reader:
        report = validate(reader)
        assert len(reader) == 2 and reader.complete
    assert report.ok and report.warnings == [
        "2 episodes carry no sha256 digests (written by an older dcwm), so damage inside their arrays cannot be "
        "detected"
    ]


# ------------------------------------------------------------------------------- 'complete' only when it is


def _disk_full(*args, **kwargs):
    raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))


def test_a_failed_hdf5_write_leaves_the_file_unfinished(tmp_path, monkeypatch):
    path = tmp_path / "d.hdf5"
    writer = HDF5Writer(path, METADATA)
    writer.write(make_episode(seed=0))
    with monkeypatch.context() as m:
        m.setattr(h5py.Group, "create_dataset", _disk_full)
        with pytest.raises(OSError):
            writer.write(make_episode(seed=1))
    writer.close()
    with open_dataset(path) as reader:
        assert not reader.complete and len(reader) == 1 and reader.incomplete_groups == ["episode_1"]
        assert validate(reader).ok


def test_a_collect_that_fails_in_another_format_leaves_its_hdf5_unfinished(tmp_path, monkeypatch):
    written = []

    def write_then_fill_the_disk(self, episode):
        if written:
            _disk_full()
        written.append(episode)

    monkeypatch.setattr(MCAPWriter, "write", write_then_fill_the_disk)
    with pytest.raises(OSError):
        collect(CollectConfig(episodes=3, formats=("hdf5", "mcap"), out=str(tmp_path), name="full"))
    with open_dataset(tmp_path / "full.hdf5") as reader:
        assert not reader.complete and len(reader) == 2  # HDF5 is written first: 2 finished episodes, kept
        assert validate(reader).ok
