"""Trained agents on the Hugging Face Hub, pulled as datasets are: the same client, endpoint, cache and naming rules
(`dcwm_pipeline.data.hub`); pushing one, with its model card, is `hub_push.py`.

`hf://USER/NAME[@REVISION]` names a Hub agent wherever a checkpoint is accepted (`finetune`/`evaluate --checkpoint`,
`collect --policy agent:…`, `load_agent`): the first use downloads it into dcwm's cache
(`<cache>/hub/agents/USER/NAME/<revision>`), checks it is a dcwm checkpoint (the `check` the checkpoint reader
passes), and later uses read the cache offline.
"""

from __future__ import annotations

import shutil
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

from dcwm_pipeline import claims
from dcwm_pipeline.data.files import replace_path
from dcwm_pipeline.data.hub import (
    _progress_bars,
    cache_dir,
    cache_entry,
    check_repo_id,
    endpoint,
    hub_errors,
    parse_hub_path,
)
from dcwm_pipeline.errors import DcwmError

AGENT_FILES = ("model.safetensors", "optim.safetensors", "state.json", "config.yaml")  # a checkpoint, less its replay
CARD, EVAL_INFO = "README.md", "eval_info.json"
LICENSE = "apache-2.0"


def hub_id(repo_id: str, revision: str | None) -> str:
    return f"hf://{repo_id}" + (f"@{revision}" if revision else "")


# ---------------------------------------------------------------------------------------------- pull


def resolve_agent(text: str | Path, check: Callable[[Path], Any]) -> Path:
    """The local checkpoint folder of `hf://USER/NAME[@REV]`: the cached copy, downloaded on first use and cached
    only once `check(folder)` (agent.checkpoint.read_checkpoint_info) passes."""
    repo_id, revision = parse_hub_path(text, "agent")
    local = cache_entry(repo_id, revision, "agents")
    if all((local / name).is_file() for name in AGENT_FILES):
        return local
    # One download per revision: a second process fetching it waits for the first, then reads its copy.
    with claims.claim(claims.file_claim(local), "agents pull", wait=True):
        if all((local / name).is_file() for name in AGENT_FILES):
            return local
        return pull_agent(repo_id, local, revision, check)


def pull_agent(repo_id: str, out: Path, revision: str | None, check: Callable[[Path], Any]) -> Path:
    """Download one revision of a Hub agent into `out` (built under a temporary name, renamed once `check` passes)."""
    from huggingface_hub import HfApi, snapshot_download
    from huggingface_hub.errors import RepositoryNotFoundError

    check_repo_id(repo_id, "agent")
    name = hub_id(repo_id, revision)
    out = Path(out)
    tmp = out.with_name(f".{out.name}.partial")
    shutil.rmtree(tmp, ignore_errors=True)
    api = HfApi(endpoint=endpoint())
    try:
        with hub_errors("pull", repo_id, revision, kind="agent"), _progress_bars(sys.stderr.isatty()):
            try:
                snapshot_download(
                    repo_id,
                    repo_type="model",
                    revision=revision,
                    local_dir=tmp,
                    endpoint=endpoint(),
                    allow_patterns=[*AGENT_FILES, CARD, EVAL_INFO],
                )
            except RepositoryNotFoundError:
                if api.repo_exists(repo_id, repo_type="dataset"):
                    raise DcwmError(
                        f"{repo_id} on the Hub is a dataset, not an agent: give it to pretrain as --dataset "
                        f"hf://{repo_id}"
                    ) from None
                raise
        shutil.rmtree(tmp / ".cache", ignore_errors=True)  # huggingface_hub's download bookkeeping
        missing = [f for f in AGENT_FILES if not (tmp / f).is_file()]
        if missing:
            raise DcwmError(f"{name} holds no dcwm agent (no {', '.join(missing)}): push one with `dcwm agents push`")
        try:
            check(tmp)  # every field checked before the copy is cached and trusted
        except DcwmError as exc:
            raise DcwmError(
                f"{name} is not a usable dcwm agent: {str(exc).replace(str(tmp.resolve()), '').strip(': ')}"
            ) from None
        replace_path(tmp, out, overwrite=True)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return out


def hub_source(path: str | Path) -> str | None:
    """`hf://USER/NAME@REV` for a folder inside dcwm's Hub cache (a pulled dataset or agent), else None."""
    root = (cache_dir() / "hub").resolve()
    try:
        rel = Path(path).resolve().relative_to(root)
    except ValueError:
        return None
    parts = rel.parts
    if len(parts) < 4 or parts[0] not in ("datasets", "agents"):
        return None
    from urllib.parse import unquote

    revision = unquote(parts[3])
    return hub_id(f"{parts[1]}/{parts[2]}", None if revision == "main" else revision)
