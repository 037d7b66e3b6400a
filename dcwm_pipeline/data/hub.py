"""Datasets on the Hugging Face Hub, with the `huggingface_hub` client: names, errors, pull and the cache (push,
which reads and converts datasets, is `hub_push.py`).

pull: one revision into a folder (built under a temporary name, renamed when whole).
`hf://USER/NAME[@REVISION]` names a Hub dataset wherever a dataset path is accepted: the first use pulls
its LeRobot files into dcwm's cache (`$DCWM_CACHE`, default ~/.cache/dcwm), later uses read the cache and
need no network.

Offline-first: every failure to reach the Hub, and every refusal from it, is one DcwmError line. The
endpoint is `$HF_ENDPOINT` (huggingface_hub's own setting), read at call time.
"""

from __future__ import annotations

import os
import re
import shutil
import sys
import urllib.parse
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

from dcwm_pipeline import claims
from dcwm_pipeline.data.files import replace_path
from dcwm_pipeline.errors import DcwmError

HUB_PREFIX = "hf://"
DEFAULT_ENDPOINT = "https://huggingface.co"
VERSION_TAG = "v3.0"  # LeRobot's CODEBASE_VERSION (checked against lerobot in the tests)
LEROBOT_PATTERNS = ["meta/*", "data/*", "videos/*", "README.md"]
EXTRA_FOLDER = "dcwm"
OWNED_FOLDERS = ("meta/", "data/", "videos/", "images/", f"{EXTRA_FOLDER}/")  # what a push replaces as a whole
# The Hub's rules (huggingface_hub's validate_repo_id): each part starts and ends with a letter, digit or '_'
_REPO_PART = r"[A-Za-z0-9_](?:[A-Za-z0-9._-]*[A-Za-z0-9_])?"
_REPO_ID = re.compile(rf"{_REPO_PART}/{_REPO_PART}")
# A branch, tag or commit (git's ref rules, narrowed): parts of letters, digits, '.', '_', '+', '-' between '/'
_REVISION_PART = re.compile(r"[A-Za-z0-9_+-](?:[A-Za-z0-9._+-]*[A-Za-z0-9_+-])?")
MAX_REPO_ID, MAX_REVISION = 96, 200


def endpoint() -> str:
    """$HF_ENDPOINT (else the Hub), which must be an http(s) URL: anything else is refused before it is used."""
    url = (os.environ.get("HF_ENDPOINT") or DEFAULT_ENDPOINT).rstrip("/")
    if not re.fullmatch(r"https?://[A-Za-z0-9.\-\[\]:]+(/[^\s]*)?", url):
        shown = url if len(url) <= 60 else url[:60] + "…"
        raise DcwmError(f"HF_ENDPOINT {shown!r} is not an http(s) URL (e.g. https://huggingface.co)")
    return url


def cache_dir() -> Path:
    return Path(os.environ.get("DCWM_CACHE") or Path.home() / ".cache" / "dcwm")


def check_repo_id(repo_id: str, kind: str = "dataset") -> str:
    """USER/NAME by the Hub's rules; it becomes two folders of the cache, so nothing else may pass."""
    if (
        not _REPO_ID.fullmatch(repo_id or "")
        or len(repo_id) > MAX_REPO_ID
        or ".." in repo_id
        or "--" in repo_id
        or repo_id.endswith(".git")
    ):
        raise DcwmError(
            f"invalid Hub {kind} name {repo_id!r}; use USER/NAME (letters, digits, '.', '_', '-'; no '..' or '--'; at "
            f"most {MAX_REPO_ID} characters)"
        )
    return repo_id


def check_revision(revision: str | None) -> str | None:
    """A branch, tag or commit name (None: main); it names a cache folder, so it must not be a path."""
    if revision is None:
        return None
    if (
        len(revision) > MAX_REVISION
        or ".." in revision
        or revision.endswith(".lock")
        or not all(_REVISION_PART.fullmatch(part) for part in revision.split("/"))
    ):
        shown = revision if len(revision) <= 60 else revision[:60] + "…"
        raise DcwmError(
            f"invalid revision {shown!r}: give a branch, tag or commit name (letters, digits, '.', '_', '+', '-', "
            f"parts joined by '/'; no '..'; at most {MAX_REVISION} characters)"
        )
    return revision


def is_hub_path(path: str | Path) -> bool:
    # Path("hf://a/b") collapses the double slash to "hf:/a/b"; accept both spellings
    return str(path).startswith(("hf://", "hf:/"))


def parse_hub_path(text: str | Path, kind: str = "dataset") -> tuple[str, str | None]:
    """'hf://USER/NAME@REV' → ('USER/NAME', 'REV'); the revision is None when not given."""
    rest = re.sub(r"^hf:/+", "", str(text))
    repo_id, at, revision = rest.partition("@")
    return check_repo_id(repo_id.strip("/"), kind), check_revision(revision if at else None)


def _reason(exc: BaseException) -> str:
    text = str(exc)
    for needle, reason in (
        ("Failed to resolve", "name resolution failed"),
        ("Name or service not known", "name resolution failed"),
        ("Connection refused", "connection refused"),
        ("timed out", "timed out"),
        ("Network is unreachable", "network unreachable"),
    ):
        if needle in text:
            return reason
    return type(exc).__name__


@contextmanager
def hub_errors(action: str, repo_id: str, revision: str | None = None, kind: str = "dataset") -> Iterator[None]:
    """Turn what huggingface_hub raises into one line that says what failed and what still works.

    The client wraps some failures (an LFS upload error becomes a RuntimeError), so the whole chain of
    causes is searched for the first exception this knows.
    """
    try:
        yield
    except DcwmError:
        raise
    except Exception as exc:
        chain, seen = [], exc
        while seen is not None and len(chain) < 10:
            chain.append(seen)
            seen = seen.__cause__ or seen.__context__
        for cause in chain:
            message = _hub_message(cause, action, repo_id, revision, kind)
            if message:
                raise DcwmError(message) from None
        raise


def _hub_message(exc: BaseException, action: str, repo_id: str, revision: str | None, kind: str) -> str | None:
    import requests
    from huggingface_hub.errors import (
        HfHubHTTPError,
        LocalEntryNotFoundError,
        OfflineModeIsEnabled,
        RepositoryNotFoundError,
        RevisionNotFoundError,
    )

    unreachable = f"cannot reach the Hugging Face Hub at {endpoint()}"
    local = "local datasets" if kind == "dataset" else "local checkpoints"
    offline_hint = f"{action} needs the Hub; {local} and already-cached hf:// {kind}s work offline"
    if isinstance(exc, OfflineModeIsEnabled):
        return f"{unreachable} (HF_HUB_OFFLINE is set); {offline_hint}"
    if isinstance(exc, RepositoryNotFoundError):
        return f"{kind} {repo_id} not found on {endpoint()} (or it is private and this token cannot see it)"
    if isinstance(exc, RevisionNotFoundError):
        return f"revision {revision!r} not found in {kind} {repo_id}"
    if isinstance(exc, LocalEntryNotFoundError):  # snapshot_download's answer when offline and nothing is cached
        return f"{unreachable} ({_reason(exc.__context__ or exc)}); {offline_hint}"
    if isinstance(exc, HfHubHTTPError):
        status = exc.response.status_code if exc.response is not None else None
        if status in (401, 403):
            return (
                f"the Hub refused to {action} {repo_id} (HTTP {status}): log in with `hf auth login` or set HF_TOKEN "
                "to a token with write access"
            )
        return f"the Hub answered HTTP {status} to {action} {repo_id}: {(str(exc).splitlines() or [''])[0]}"
    if isinstance(
        exc, (requests.exceptions.InvalidURL, requests.exceptions.MissingSchema, requests.exceptions.InvalidSchema)
    ):
        return f"{unreachable}: the address is not a valid URL ({(str(exc).splitlines() or [''])[0][:120]})"
    if isinstance(exc, (requests.ConnectionError, requests.Timeout)):
        return f"{unreachable} ({_reason(exc)}); {offline_hint}"
    return None


@contextmanager
def _progress_bars(enabled: bool) -> Iterator[None]:
    """huggingface_hub's tqdm bars help in a terminal and clutter logs and tests everywhere else."""
    from huggingface_hub.utils import are_progress_bars_disabled, disable_progress_bars, enable_progress_bars

    was_disabled = are_progress_bars_disabled()
    if not enabled:
        disable_progress_bars()
    try:
        yield
    finally:
        if not was_disabled:
            enable_progress_bars()


# ---------------------------------------------------------------------------------------------- pull


@dataclass
class PullResult:
    path: Path
    repo_id: str
    revision: str
    files: int
    version_tag: bool  # the repository carries LeRobot's v3.0 tag


def pull(
    repo_id: str, out: Path, revision: str | None = None, overwrite: bool = False, lerobot_only: bool = False
) -> PullResult:
    """Download one revision of a Hub dataset into `out` and check it is a LeRobot v3.0 dataset."""
    check_repo_id(repo_id)
    check_revision(revision)
    out = Path(out)
    with claims.claim(claims.file_claim(out), "datasets pull"):  # the download folder below is this process's alone
        return _pull(repo_id, out, revision, overwrite, lerobot_only)


def _pull(repo_id: str, out: Path, revision: str | None, overwrite: bool, lerobot_only: bool) -> PullResult:
    from huggingface_hub import HfApi, snapshot_download

    from dcwm_pipeline.data.files import check_output
    from dcwm_pipeline.data.lerobot_io import check_lerobot_folder

    check_output(out, overwrite)
    tmp = out.with_name(f".{out.name}.partial")
    if tmp.exists():
        shutil.rmtree(tmp, ignore_errors=True)
    api = HfApi(endpoint=endpoint())
    try:
        with hub_errors("pull", repo_id, revision), _progress_bars(sys.stderr.isatty()):
            refs = api.list_repo_refs(repo_id, repo_type="dataset")
            snapshot_download(
                repo_id,
                repo_type="dataset",
                revision=revision,
                local_dir=tmp,
                endpoint=endpoint(),
                allow_patterns=LEROBOT_PATTERNS if lerobot_only else None,
            )
        shutil.rmtree(tmp / ".cache", ignore_errors=True)  # huggingface_hub's download bookkeeping
        try:
            check_lerobot_folder(tmp)
        except DcwmError as exc:
            raise DcwmError(
                f"{repo_id}@{revision or 'main'} is not a usable LeRobot dataset: "
                f"{str(exc).replace(str(tmp), '').strip(': ')}"
            ) from None
        files = sum(1 for p in tmp.rglob("*") if p.is_file())
        replace_path(tmp, out, overwrite)
    finally:
        if tmp.exists():
            shutil.rmtree(tmp, ignore_errors=True)
    tags = {t.name for t in refs.tags}
    return PullResult(out, repo_id, revision or "main", files, VERSION_TAG in tags)


def cache_entry(repo_id: str, revision: str | None, folder: str = "datasets") -> Path:
    """The cache folder of one revision: one folder per revision ('refs/pr/1' → 'refs%2Fpr%2F1'), and
    always inside the cache root (<cache>/hub/<folder>), even through a symlink planted in the cache."""
    root = cache_dir() / "hub" / folder
    local = root / check_repo_id(repo_id) / urllib.parse.quote(check_revision(revision) or "main", safe="")
    if not local.resolve().is_relative_to(root.resolve()):
        raise DcwmError(
            f"the cache folder of hf://{repo_id}@{revision or 'main'} ({local}) leads outside the cache {root}; "
            "remove it"
        )
    return local


def resolve_hub_path(text: str) -> Path:
    """The local folder of `hf://USER/NAME[@REV]`: the cached copy, pulled on first use."""
    repo_id, revision = parse_hub_path(text)
    local = cache_entry(repo_id, revision)
    if (local / "meta" / "info.json").is_file():
        return local
    # One download per revision: a second process fetching it waits for the first, then reads its copy.
    with claims.claim(claims.file_claim(local), "datasets pull", wait=True):
        if not (local / "meta" / "info.json").is_file():
            pull(repo_id, local, revision, overwrite=True, lerobot_only=True)
    return local
