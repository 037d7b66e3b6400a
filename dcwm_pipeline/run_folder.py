"""Run folders: the default name, and what an existing output meets (refused, resumed or replaced).

Every command names its default folder one way:

    runs/<command>/<YYYYmmdd-HHMMSS>_<suite>-<task>_<kind>_<seed>

`<suite>-<task>` is the environment id with its `/` as `-` (mw/reach-v3 → mw-reach-v3, dmc/walker-walk →
dmc-walker-walk); `<kind>` says what ran: pretrain's preset (tiny, small, paper), finetune's start (finetune from a
checkpoint, scratch), evaluate's actor (a checkpoint's mode mppi or policy; a reference policy's name, scripted or
random). E.g. runs/finetune/20261217-133000_mw-reach-v3_finetune_0.

An output that exists is refused unless `--overwrite` replaces it (or, for a training run, `--resume` continues
it); the refusal is one message, `already_exists`, written once for every command and data writer. A run folder is
claimed (claims.py) before any of this is looked at, and held for the run's life: a second process on the same
folder is refused in one line that names the first.
"""

from __future__ import annotations

import shutil
from collections.abc import Callable
from contextlib import ExitStack
from datetime import datetime
from pathlib import Path
from typing import Any

import yaml

from dcwm_pipeline import claims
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


def claimed(folder: Path, command: str, held: ExitStack, wait: bool = False) -> None:
    """Claim `folder` for `command` until `held` closes (claims.py: a second process is refused in one line, naming
    who holds it); a folder this made and leaves empty (a refused run) is removed then."""
    folder = Path(folder)
    if folder.exists() and not folder.is_dir():
        raise DcwmError(f"--out {folder} is a file, not a run folder; give a folder")
    fresh = not folder.exists()
    if fresh:
        held.callback(remove_if_empty, folder)  # runs after the claim's release (an ExitStack unwinds in reverse)
    held.enter_context(claims.claim(claims.folder_claim(folder), command, wait=wait))


def contents(folder: Path) -> list[Path]:
    """What a run folder holds, its claim aside."""
    return [p for p in folder.iterdir() if not claims.is_claim_file(p)] if folder.is_dir() else []


def clear(folder: Path) -> None:
    """Empty a claimed folder for `--overwrite`, keeping the claim (removing it would let a second process in)."""
    for p in contents(folder):
        if p.is_dir() and not p.is_symlink():
            shutil.rmtree(p)
        else:
            p.unlink()


def prepare_run_dir(
    run_dir: Path, resume: bool, overwrite: bool, check_resumable: Callable[[Path], Any], command: str, held: ExitStack
) -> bool:
    """Claim a training run's folder until `held` closes, and create it; an existing one needs `resume` (returns
    True; it must be `command`'s run and `check_resumable(run_dir)` must pass) or `overwrite` (it is emptied)."""
    claimed(run_dir, command, held)
    resuming = False
    if contents(run_dir):
        if resume:
            owner = made_by(run_dir)
            if owner is not None and owner != command:
                raise DcwmError(
                    f"{run_dir} is a {owner} run: `dcwm {command} --resume` continues {command} runs only; give "
                    f"another --out (or `dcwm {owner} --resume`)"
                )
            check_resumable(run_dir)  # a folder without a checkpoint cannot be resumed
            resuming = True
        elif overwrite:
            clear(run_dir)
        else:
            raise already_exists(run_dir, resumable=True)
    elif resume:
        raise DcwmError(f"nothing to resume: {run_dir} has no checkpoint")
    return resuming


def made_by(run_dir: Path) -> str | None:
    """The command that made a run folder (its config.yaml's `command`), None where it does not say."""
    try:
        record = yaml.safe_load((Path(run_dir) / "config.yaml").read_text())
    except (OSError, yaml.YAMLError):
        return None
    command = record.get("command") if isinstance(record, dict) else None
    return command if isinstance(command, str) else None


def remove_if_empty(run_dir: Path) -> None:
    """Undo `claimed` for a run refused before it wrote anything."""
    if run_dir.is_dir() and not any(run_dir.iterdir()):
        run_dir.rmdir()


def prepare_out_dir(out: Path, overwrite: bool, command: str, held: ExitStack) -> None:
    """Claim an output folder that is written whole each time (evaluate's) until `held` closes, and create it; a
    non-empty one needs `overwrite` (it is emptied)."""
    claimed(out, command, held)
    if contents(out):
        if not overwrite:
            raise already_exists(out)
        clear(out)
