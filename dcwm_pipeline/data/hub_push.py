"""Push a dataset to the Hugging Face Hub: the LeRobot v3.0 layout (converted first when the source is HDF5/MCAP),
optionally the HDF5/MCAP files under `dcwm/`, and a generated dataset card, as one commit; then the `v3.0` tag on
that commit, which is how LeRobot marks (and finds) the format version of a dataset repository."""

from __future__ import annotations

import sys
import tempfile
from dataclasses import dataclass, field
from pathlib import Path

from dcwm_pipeline.data import dataset_format, open_dataset
from dcwm_pipeline.data.cards import LICENSE, dataset_card
from dcwm_pipeline.data.convert import checked_episodes, write_dataset
from dcwm_pipeline.data.hub import (
    EXTRA_FOLDER,
    OWNED_FOLDERS,
    VERSION_TAG,
    _progress_bars,
    check_repo_id,
    endpoint,
    hub_errors,
    is_hub_path,
)
from dcwm_pipeline.data.summary import summarize
from dcwm_pipeline.errors import DcwmError


@dataclass
class PushResult:
    repo_id: str
    url: str
    commit: str
    tag: str
    files: list[str] = field(default_factory=list)  # uploaded
    deleted: list[str] = field(default_factory=list)  # left by an earlier push, removed in the same commit


def push(
    path: str | Path,
    repo_id: str,
    private: bool = False,
    include: tuple[str, ...] = (),
    license: str | None = None,
    force: bool = False,
) -> PushResult:
    """Upload a dataset (any format) to the Hub as LeRobot v3.0 + card (+ `include` formats), tag it v3.0. An episode
    `validate` would report stops it before the Hub is asked anything, unless `force`."""
    from huggingface_hub import CommitOperationAdd, CommitOperationDelete, HfApi

    check_repo_id(repo_id)
    unknown = [f for f in include if f not in ("hdf5", "mcap")]
    if unknown:
        raise DcwmError(f"--include takes hdf5 and/or mcap, not {', '.join(unknown)}")
    if is_hub_path(path):
        raise DcwmError("push takes a local dataset; pull the hf:// dataset first")
    name = repo_id.split("/")[1]
    with tempfile.TemporaryDirectory(prefix="dcwm-push-") as staging, open_dataset(path) as reader:
        staging = Path(staging)
        if len(reader) == 0:
            raise DcwmError(f"{path} holds no episodes; nothing to push")
        if not force:  # nothing invalid leaves this machine as a clean-looking shared dataset
            for _ in checked_episodes(reader, str(path)):
                pass
        api = HfApi(endpoint=endpoint())
        with hub_errors("push", repo_id):  # first, so an unreachable Hub or a missing login fails before any work
            api.create_repo(repo_id, repo_type="dataset", private=private, exist_ok=True)
        summary = summarize(reader)
        source_format = dataset_format(reader)
        if source_format == "lerobot":
            lerobot_root = Path(reader.path)
        else:
            lerobot_root = staging / f"{name}.lerobot"
            write_dataset(iter(reader), "lerobot", lerobot_root, reader.metadata, reader.config_text)
        extras: dict[str, Path] = {}
        for fmt in dict.fromkeys(include):
            if fmt == source_format:
                extras[f"{EXTRA_FOLDER}/{name}.{fmt}"] = Path(reader.path)
            else:
                target = staging / f"{name}.{fmt}"
                write_dataset(iter(reader), fmt, target, reader.metadata, reader.config_text)
                extras[f"{EXTRA_FOLDER}/{name}.{fmt}"] = target
        operations = []
        for file in sorted(p for p in lerobot_root.rglob("*") if p.is_file()):
            rel = file.relative_to(lerobot_root).as_posix()
            if rel.startswith(("images/", ".cache/")) or rel == "README.md":
                continue
            operations.append(CommitOperationAdd(path_in_repo=rel, path_or_fileobj=str(file)))
        for rel, file in extras.items():
            operations.append(CommitOperationAdd(path_in_repo=rel, path_or_fileobj=str(file)))
        card = dataset_card(summary, repo_id, list(extras), license or LICENSE)
        operations.append(CommitOperationAdd(path_in_repo="README.md", path_or_fileobj=card.encode()))

        with hub_errors("push", repo_id), _progress_bars(sys.stderr.isatty()):
            # Files a previous push left in the dataset's folders would be read as part of this one (LeRobot
            # globs data/*/*.parquet): delete the ones this push does not replace, in the same commit.
            uploading = {op.path_in_repo for op in operations}
            stale = [
                p
                for p in api.list_repo_files(repo_id, repo_type="dataset")
                if p.startswith(OWNED_FOLDERS) and p not in uploading
            ]
            operations += [CommitOperationDelete(path_in_repo=p) for p in stale]
            commit = api.create_commit(
                repo_id,
                operations,
                repo_type="dataset",
                commit_message=f"dcwm: {summary.episodes} episodes of {reader.metadata.env_id} (LeRobot {VERSION_TAG})",
            )
            refs = api.list_repo_refs(repo_id, repo_type="dataset")
            if any(t.name == VERSION_TAG for t in refs.tags):  # the tag moves to the newest push, as lerobot does
                api.delete_tag(repo_id, tag=VERSION_TAG, repo_type="dataset")
            api.create_tag(repo_id, tag=VERSION_TAG, revision=commit.oid, repo_type="dataset")
        return PushResult(
            repo_id, f"{endpoint()}/datasets/{repo_id}", commit.oid, VERSION_TAG, sorted(uploading), sorted(stale)
        )
