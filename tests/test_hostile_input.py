"""Hostile input (issue 14): names are names, the Hub cache stays the cache, and damage is damage.

Each test crafts its files with h5py or plain bytes, as a hostile user or a bad disk would, and checks
what the reader, `validate`, `convert` and `collect` make of them.
"""

import os

import pytest
from cli_helpers import assert_user_error, run

from dcwm_pipeline import config
from dcwm_pipeline.collect import CollectConfig, collect
from dcwm_pipeline.data import hub, open_dataset
from dcwm_pipeline.errors import DcwmError


def files_under(folder):
    return sorted(str(p.relative_to(folder)) for p in folder.rglob("*"))


# ------------------------------------------------------------------------------- hf:// names and the cache

def test_hub_revisions_are_branch_tag_or_commit_names():
    for good in ("main", "v3.0", "refs/pr/1", "refs/convert/parquet", "0123456789abcdef0123456789abcdef01234567"):
        assert hub.parse_hub_path(f"hf://alice/reach@{good}") == ("alice/reach", good)
    for bad in ("../../x", "a/../b", "/abs", "a//b", "a/", ".hidden", "v1.", "a b", "a\\b", "x@{1}", "",
                "r" * 201):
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
    assert hub.cache_entry("a/b", "refs/pr/1").parent == cache / "hub" / "datasets" / "a" / "b"  # one folder per revision


def test_cli_refuses_a_revision_that_is_a_path_in_one_line(tmp_path, monkeypatch):
    monkeypatch.setenv("DCWM_CACHE", str(tmp_path / "cache"))  # run() passes the environment on
    monkeypatch.setenv("HF_ENDPOINT", "http://127.0.0.1:9")
    assert_user_error(run("datasets", "inspect", "hf://a/b@../../../../../escaped"), "invalid revision")
    assert_user_error(run("datasets", "pull", "a/b", "--revision", "../x", "--out", tmp_path / "p"), "invalid revision")
    assert files_under(tmp_path) == []


# ------------------------------------------------------------------------------- file and preset names

def test_collect_names_are_file_names_not_paths(tmp_path):
    out = tmp_path / "out"
    assert_user_error(run("collect", "--episodes", "1", "--name", "../escaped", "--out", out), "must be a plain file name")
    assert_user_error(run("collect", "--episodes", "1", "--name", tmp_path / "absolute", "--out", out),
                      "must be a plain file name")
    for name in ("a/b", "..", "", "a\\b"):
        with pytest.raises(DcwmError, match="must be a plain file name"):
            collect(CollectConfig(episodes=1, name=name, out=str(out)))
    assert files_under(tmp_path) == []


def test_presets_are_names_under_configs_agent(tmp_path):
    assert config.check_config_name("agent", "tiny") == config.CONFIGS_DIR / "agent" / "tiny.yaml"
    (tmp_path / "evil.yaml").write_text("latent_dim: 1\n")
    relative = os.path.relpath(tmp_path / "evil", config.CONFIGS_DIR / "agent")
    for bad in (relative, str(tmp_path / "evil"), "../env/metaworld", "tiny/..", "", "nope", "ti ny"):
        with pytest.raises(DcwmError, match="unknown preset .*choose from paper, small, tiny"):
            config.check_config_name("agent", bad)
