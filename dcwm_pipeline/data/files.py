"""Output-path rules shared by every writer: refuse to clobber, fail early and in one line, appear only whole."""

from __future__ import annotations

import os
import shutil
from pathlib import Path
from typing import Any

from dcwm_pipeline.errors import DcwmError
from dcwm_pipeline.run_folder import already_exists


def check_file_name(name: str, what: str) -> str:
    """A name the user gives to a file is a name, not a path: joined to its folder it must stay there."""
    if not name or ".." in name or any(c in name for c in "/\\\0") or Path(name).is_absolute():
        raise DcwmError(
            f"{what} {name!r} must be a plain file name (not empty; no '/', '\\' or '..'); the folder is given by --out"
        )
    return name


def prepare_output(path: Path, overwrite: bool) -> Path:
    """Make sure `path` can be created: parent exists and is writable; an existing path needs `overwrite`."""
    path = Path(path)
    if path.exists() or path.is_symlink():
        if not overwrite:
            raise already_exists(path)
        if path.is_dir() and not path.is_symlink():
            shutil.rmtree(path)
        else:
            path.unlink()
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise DcwmError(f"cannot create folder {path.parent}: {exc.strerror}") from None
    if not os.access(path.parent, os.W_OK):
        raise DcwmError(f"cannot write to {path.parent}: permission denied")
    return path


def replace_path(src: Path, dst: Path, overwrite: bool) -> None:
    """Rename a finished file or folder `src` to `dst`; an existing `dst` (allowed by `overwrite`) is
    moved aside first and deleted only after the new one is in place, so no moment loses both."""
    src, dst = Path(src), Path(dst)
    backup = None
    if dst.exists() or dst.is_symlink():
        if not overwrite:
            raise already_exists(dst)
        backup = dst.with_name(f".{dst.name}.old")
        _remove(backup)
        os.replace(dst, backup)
    os.replace(src, dst)
    if backup is not None:
        _remove(backup)


def _remove(path: Path) -> None:
    if path.is_dir() and not path.is_symlink():
        shutil.rmtree(path)
    elif path.exists() or path.is_symlink():
        path.unlink()


def save_figure(fig: Any, path: Path, **savefig_kwargs: Any) -> None:
    """A matplotlib figure as a PNG under its final name only once whole (a full disk leaves nothing half-written)."""
    tmp = path.with_name(f".{path.name}.partial")
    try:
        fig.savefig(tmp, dpi=100, format="png", **savefig_kwargs)
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)


def check_output(out: Path, overwrite: bool, sources: list[Path] = ()) -> None:
    """Refuse an existing output without `overwrite`, and an output that is one of the sources."""
    out = Path(out)
    for src in sources:
        if Path(src).exists() and out.exists() and out.resolve() == Path(src).resolve():
            raise DcwmError(f"--out {out} is the source dataset; write to another path")
    if (out.exists() or out.is_symlink()) and not overwrite:
        raise already_exists(out)
