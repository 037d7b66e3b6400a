"""push / pull / hf:// with the real huggingface_hub client against a local stand-in for the Hub's endpoints."""

import hashlib
import json
import os
import socket
import subprocess

import pytest
import yaml
from conftest import DCWM, assert_same_episode, assert_user_error

from dcwm_pipeline.data import open_dataset
from dcwm_pipeline.data.hub import VERSION_TAG, parse_hub_path, pull
from dcwm_pipeline.data.hub_push import push
from dcwm_pipeline.errors import DcwmError

pytestmark = pytest.mark.usefixtures("isolated_hf_caches")  # LeRobot reads build Arrow caches: keep them in tmp

LEROBOT_FILES = {
    "meta/info.json",
    "meta/stats.json",
    "meta/tasks.parquet",
    "meta/dcwm.json",
    "meta/episodes/chunk-000/file-000.parquet",
    "data/chunk-000/file-000.parquet",
}


def routes(state) -> list[str]:
    """The request log with ids and hashes folded, so a sequence reads like the protocol."""
    out = []
    for method, path in state.log:
        if path.startswith("/lfs-upload/"):
            path = "/lfs-upload/<sha256>"
        elif "/resolve/" in path:
            path = path.split("/resolve/")[0] + "/resolve/<commit>/<file>"
        elif "/tag/" in path and method == "POST":
            path = path.split("/tag/")[0] + "/tag/<commit>"
        out.append(f"{method} {path}")
    return out


def test_push_uploads_lerobot_layout_card_and_files_in_one_commit_then_tags_v3(hub, small_datasets):
    result = push(small_datasets["hdf5"], "alice/reach", include=("hdf5", "mcap"))
    calls = routes(hub.state)
    assert calls[:6] == [
        "POST /api/repos/create",
        "GET /api/datasets/alice/reach/tree/main",
        "POST /api/validate-yaml",
        "POST /api/datasets/alice/reach/preupload/main",
        "GET /api/datasets/alice/reach/revision/main",
        "POST /datasets/alice/reach.git/info/lfs/objects/batch",
    ]
    lfs_puts = calls.count("PUT /lfs-upload/<sha256>")
    assert calls[6 + lfs_puts :] == [
        "POST /api/datasets/alice/reach/commit/main",
        "GET /api/datasets/alice/reach/refs",
        "POST /api/datasets/alice/reach/tag/<commit>",
    ]
    repo = hub.state.repos["alice/reach"]
    assert len(repo.commits) == 2 and repo.branches["main"] == result.commit  # initial commit + ours
    assert repo.tags == {"v3.0": result.commit} and result.tag == VERSION_TAG
    files = repo.resolve("main").files
    assert set(files) == LEROBOT_FILES | {"README.md", ".gitattributes", "dcwm/reach.hdf5", "dcwm/reach.mcap"}
    lfs = {p for p, (_, in_lfs) in files.items() if in_lfs}
    assert lfs_puts == len(lfs) == 5 and {p for p in lfs if p.endswith(".parquet")} == {
        p for p in files if p.endswith(".parquet")
    }
    assert files["dcwm/reach.hdf5"][0] == small_datasets["hdf5"].read_bytes()  # the source file itself, untouched
    assert json.loads(files["meta/info.json"][0])["codebase_version"] == "v3.0"


def test_pull_gets_a_dataset_equal_to_the_one_pushed(hub, small_datasets, tmp_path):
    push(small_datasets["mcap"], "alice/reach", include=("hdf5",))
    hub.state.log.clear()
    result = pull("alice/reach", tmp_path / "pulled")
    calls = routes(hub.state)
    assert calls[:2] == ["GET /api/datasets/alice/reach/refs", "GET /api/datasets/alice/reach/revision/main"]
    assert sorted(set(calls[2:])) == [
        "GET /datasets/alice/reach/resolve/<commit>/<file>",
        "HEAD /datasets/alice/reach/resolve/<commit>/<file>",
    ]
    assert result.version_tag and result.files == 9 and not (tmp_path / "pulled/.cache").exists()
    with (
        open_dataset(small_datasets["mcap"]) as src,
        open_dataset(tmp_path / "pulled") as got,
        open_dataset(tmp_path / "pulled/dcwm/reach.hdf5") as extra,
    ):
        assert src.metadata == got.metadata == extra.metadata and src.config_text == got.config_text
        for i in range(len(src)):
            assert_same_episode(src.episode(i), got.episode(i))
            assert_same_episode(src.episode(i), extra.episode(i))
    with pytest.raises(DcwmError, match="already exists"):
        pull("alice/reach", tmp_path / "pulled")
    with pytest.raises(DcwmError, match="revision 'nope' not found"):
        pull("alice/reach", tmp_path / "other", revision="nope")
    assert not (tmp_path / "other").exists() and not (tmp_path / ".other.partial").exists()


def test_pushing_again_moves_the_tag_and_reuses_stored_lfs_objects(hub, small_datasets, tmp_path):
    from dcwm_pipeline.data.convert import convert_dataset

    folder = convert_dataset(small_datasets["hdf5"], "lerobot", tmp_path / "reach.lerobot").path
    first = push(folder, "alice/reach")  # a LeRobot folder is pushed as it is
    hub.state.log.clear()
    second = push(folder, "alice/reach")
    calls = routes(hub.state)
    assert "DELETE /api/datasets/alice/reach/tag/v3.0" in calls
    assert calls.index("DELETE /api/datasets/alice/reach/tag/v3.0") < calls.index(
        "POST /api/datasets/alice/reach/tag/<commit>"
    )
    assert "PUT /lfs-upload/<sha256>" not in calls  # the LFS batch said those objects exist: nothing re-sent
    repo = hub.state.repos["alice/reach"]
    assert second.commit != first.commit and repo.tags == {"v3.0": second.commit}
    assert second.deleted == []


def test_push_deletes_what_an_earlier_push_left_in_the_dataset_folders(hub, small_datasets):
    push(small_datasets["hdf5"], "alice/reach", include=("hdf5", "mcap"))
    repo = hub.state.repos["alice/reach"]
    repo.commits[-1].files["data/chunk-000/file-001.parquet"] = (b"PAR1 stale", True)  # e.g. a bigger earlier dataset
    repo.commits[-1].files["notes.txt"] = (b"the owner's own file", False)
    hub.state.log.clear()
    result = push(small_datasets["mcap"], "alice/reach")
    assert "GET /api/datasets/alice/reach/tree/main" in routes(hub.state)  # the file listing
    assert result.deleted == ["data/chunk-000/file-001.parquet", "dcwm/reach.hdf5", "dcwm/reach.mcap"]
    files = repo.resolve("main").files
    assert set(files) == LEROBOT_FILES | {"README.md", ".gitattributes", "notes.txt"}


def test_dataset_card_describes_the_data_and_how_to_load_it(hub, small_datasets):
    push(small_datasets["hdf5"], "alice/reach", include=("mcap",))
    card = hub.state.repos["alice/reach"].resolve("main").files["README.md"][0].decode()
    front = yaml.safe_load(card.split("---")[1])
    assert front["license"] == "apache-2.0" and "LeRobot" in front["tags"] and "metaworld" in front["tags"]
    assert front["configs"] == [{"config_name": "default", "data_files": "data/*/*.parquet"}]
    assert hub.state.cards == [front]  # the stand-in's validate-yaml saw and accepted it
    for fragment in (
        "`reach-v3` (metaworld)",
        "action repeat 2, 40 Hz control, at most 100 agent steps",
        "`scripted` (noise: epsilon=0.05, expert=SawyerReachV3Policy, noise=0.1)",
        "| episodes | 3 |",
        "| steps | 300",
        "100.0% of episodes succeed",
        "| dcwm version | 0.1.0 (schema 1.0) |",
        "| license | apache-2.0 |",
        "`observation.images.corner2` | image | [32, 32, 3]",
        "`dcwm/reach.mcap`",
        "dcwm datasets pull alice/reach",
        'open_dataset("hf://alice/reach")',
        'LeRobotDataset("alice/reach", revision="v3.0")',
    ):
        assert fragment in card, fragment


def test_hf_paths_pull_once_then_work_from_the_cache_offline(hub, small_datasets, monkeypatch):
    push(small_datasets["hdf5"], "alice/reach", include=("hdf5",))
    hub.state.log.clear()
    with open_dataset("hf://alice/reach") as reader:
        assert len(reader) == 3
    assert not any("dcwm/reach.hdf5" in p for _, p in hub.state.log)  # hf:// fetches only the LeRobot files
    fetched = len(hub.state.log)
    with open_dataset("hf://alice/reach") as reader:
        assert len(reader) == 3
    assert len(hub.state.log) == fetched  # cached: no second request
    with open_dataset("hf://alice/reach@v3.0") as reader:  # another revision is another cache entry
        assert len(reader) == 3
    monkeypatch.setenv("HF_ENDPOINT", _dead_endpoint())
    with open_dataset("hf://alice/reach") as reader:
        assert reader.metadata.env_id == "mw/reach-v3"
    with pytest.raises(DcwmError, match="cannot reach the Hugging Face Hub"):
        open_dataset("hf://alice/other")


def test_private_repos_need_a_token_to_read(hub, small_datasets, tmp_path, monkeypatch):
    push(small_datasets["hdf5"], "alice/secret", private=True)
    assert hub.state.repos["alice/secret"].private
    monkeypatch.delenv("HF_TOKEN")
    monkeypatch.setenv("HF_HUB_DISABLE_IMPLICIT_TOKEN", "1")
    with pytest.raises(DcwmError, match=r"not found on .* \(or it is private"):
        pull("alice/secret", tmp_path / "secret")


def test_hub_names_are_checked():
    assert parse_hub_path("hf://alice/reach@v3.0") == ("alice/reach", "v3.0")
    assert parse_hub_path("hf:/alice/reach") == ("alice/reach", None)  # what Path() makes of hf://
    for bad in ("hf://alice", "hf://a/b/c", "hf://al ice/x"):
        with pytest.raises(DcwmError, match="invalid Hub dataset name"):
            parse_hub_path(bad)


def _dead_endpoint() -> str:
    """A loopback port nothing listens on: connections are refused at once."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    return f"http://127.0.0.1:{port}"


def _cli(*args, env):
    """A real `dcwm` process: huggingface_hub reads HF_ENDPOINT, HF_TOKEN and HF_HOME once, at import, so a user's
    settings take effect as they do only in a fresh process (the in-process tests above patch its constants)."""
    return subprocess.run(
        [*DCWM, *args], capture_output=True, text=True, timeout=300, env={**os.environ, "COLUMNS": "200", **env}
    )


def test_every_hub_command_says_in_one_line_when_the_hub_is_unreachable(small_datasets, tmp_path):
    env = {
        "HF_ENDPOINT": _dead_endpoint(),
        "HF_TOKEN": "hf_x",
        "HF_HOME": str(tmp_path / "hf"),
        "DCWM_CACHE": str(tmp_path / "c"),
    }
    for args in (
        ["datasets", "push", str(small_datasets["hdf5"]), "--repo-id", "alice/reach"],
        ["datasets", "pull", "alice/reach", "--out", str(tmp_path / "p")],
        ["datasets", "inspect", "hf://alice/reach"],
    ):
        result = _cli(*args, env=env)
        assert_user_error(result, "cannot reach the Hugging Face Hub at http://127.0.0.1:")
        assert "connection refused" in result.stderr
    assert not (tmp_path / "p").exists()


def test_cli_push_pull_round_trip_and_missing_login(hub, small_datasets, tmp_path):
    env = {"HF_ENDPOINT": hub.url, "HF_HOME": str(tmp_path / "hf"), "DCWM_CACHE": str(tmp_path / "c")}
    no_login = _cli(
        "datasets",
        "push",
        str(small_datasets["hdf5"]),
        "--repo-id",
        "alice/reach",
        env={**env, "HF_TOKEN": "", "HF_HUB_DISABLE_IMPLICIT_TOKEN": "1"},
    )
    assert_user_error(no_login, "the Hub refused to push alice/reach (HTTP 401): log in")
    pushed = _cli(
        "datasets",
        "push",
        str(small_datasets["hdf5"]),
        "--repo-id",
        "alice/reach",
        "--private",
        env={**env, "HF_TOKEN": "hf_x"},
    )
    assert pushed.returncode == 0, pushed.stderr
    assert "pushed 7 files to" in pushed.stdout and "tag v3.0" in pushed.stdout
    pulled = _cli(
        "datasets", "pull", "hf://alice/reach@v3.0", "--out", str(tmp_path / "got"), env={**env, "HF_TOKEN": "hf_x"}
    )
    assert pulled.returncode == 0, pulled.stderr
    assert "pulled alice/reach@v3.0: 8 files" in pulled.stdout
    digest = hashlib.sha256((tmp_path / "got/data/chunk-000/file-000.parquet").read_bytes()).hexdigest()
    assert digest in hub.state.lfs


def test_lerobot_itself_loads_a_pushed_dataset_from_the_hub_by_its_v3_tag(hub, small_datasets, tmp_path):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    push(small_datasets["hdf5"], "alice/reach", include=("hdf5",))
    hub.state.log.clear()
    ds = LeRobotDataset("alice/reach", root=tmp_path / "lerobot_root", revision="v3.0", video_backend="pyav")
    calls = routes(hub.state)
    assert calls[:2] == ["GET /api/datasets/alice/reach/refs", "GET /api/datasets/alice/reach/revision/v3.0"]
    assert ds.num_episodes == 3 and len(ds) == 303
    with open_dataset(small_datasets["hdf5"]) as reader:
        first = reader.episode(0)
    assert ds[0]["observation.state"].numpy().tolist() == first.observations[0].tolist()
