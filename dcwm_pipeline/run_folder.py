"""Run folders: the default name, and what an existing output meets (refused, resumed or replaced).

Every command names its default folder one way:

    runs/<command>/<YYYYmmdd-HHMMSS>_<suite>-<task>_<kind>_<seed>

`<suite>-<task>` is the environment id with its `/` as `-` (mw/reach-v3 → mw-reach-v3, dmc/walker-walk →
dmc-walker-walk); `<kind>` says what ran: pretrain's preset (tiny, small, paper), finetune's start (finetune from a
checkpoint, scratch), evaluate's actor (a checkpoint's mode mppi or policy; a reference policy's name, scripted or
random). E.g. runs/finetune/20261217-133000_mw-reach-v3_finetune_0.

An output that exists is refused unless `--overwrite` replaces it (or, for a training run, `--resume` continues
it); the refusal is one message, `already_exists`, written once for every command and data writer.
"""

from __future__ import annotations

import shutil
from collections.abc import Callable
from datetime import datetime
from pathlib import Path
from typing import Any

from dcwm_pipeline.errors import DcwmError


def default_run_dir(command: str, env_id: str, kind: str, seed: int, now: datetime | None = None) -> Path:
    """runs/<command>/<YYYYmmdd-HHMMSS>_<suite>-<task>_<kind>_<seed> (see the module's doc)."""
    stamp = f"{now or datetime.now():%Y%m%d-%H%M%S}"
    return Path("runs") / command / f"{stamp}_{env_id.replace('/', '-')}_{kind}_{seed}"


def run_dir(out: str | None, command: str, env_id: str, kind: str, seed: int) -> Path:
    """The folder a user gave (`--out`), else the command's default."""
    return Path(out) if out else default_run_dir(command, env_id, kind, seed)


def already_exists(path: Path | str, resumable: bool = False) -> DcwmError:
    """The one refusal of an existing output: raise it. `resumable`: a training run, which `--resume` continues."""
    if resumable:
        return DcwmError(f"{path} already exists; pass --resume to continue it or --overwrite to replace it")
    return DcwmError(f"{path} already exists; pass --overwrite to replace it")


def prepare_run_dir(run_dir: Path, resume: bool, overwrite: bool, check_resumable: Callable[[Path], Any]) -> bool:
    """Create a training run's folder; an existing one needs `resume` (returns True; `check_resumable(run_dir)` raises
    when it cannot be resumed) or `overwrite` (it is replaced)."""
    resuming = False
    if run_dir.exists() and not run_dir.is_dir():
        raise DcwmError(f"--out {run_dir} is a file, not a run folder; give a folder")
    if run_dir.exists() and any(run_dir.iterdir()):
        if resume:
            check_resumable(run_dir)  # a folder without a checkpoint cannot be resumed
            resuming = True
        elif overwrite:
            shutil.rmtree(run_dir)
        else:
            raise already_exists(run_dir, resumable=True)
    elif resume:
        raise DcwmError(f"nothing to resume: {run_dir} has no checkpoint")
    run_dir.mkdir(parents=True, exist_ok=True)
    return resuming


def remove_if_empty(run_dir: Path) -> None:
    """Undo `prepare_run_dir` for a run refused before it wrote anything."""
    if run_dir.is_dir() and not any(run_dir.iterdir()):
        run_dir.rmdir()


def prepare_out_dir(out: Path, overwrite: bool) -> None:
    """Empty an output folder that is written whole each time (evaluate's): a non-empty one needs `overwrite`.
    The folder itself is made by its first file's writer."""
    if out.exists() and any(out.iterdir()):
        if not overwrite:
            raise already_exists(out)
        shutil.rmtree(out)
