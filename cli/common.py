"""What every command shares: consoles, the one-line error convention and exit codes, small formatting helpers.

Exit codes (docs/guide/dataset-format.md, "Exit codes"): 0 success; 1 `validate` found problems in the data (`doctor`: a
check failed); 2 a user error — a bad flag value, a bad file, a full disk, a read-only folder; 3 an internal error (a
bug), reported in one line that names a log file holding the traceback; 130 interrupted."""

from __future__ import annotations

import functools
import os
import sys
import tempfile
import traceback
from collections.abc import Callable
from contextvars import ContextVar
from datetime import datetime
from pathlib import Path
from typing import Any, TypeVar

import click
import typer
from rich.console import Console
from rich.text import Text

from dcwm_pipeline.errors import (
    EXIT_INTERNAL_ERROR,
    EXIT_INTERRUPTED,
    EXIT_USER_ERROR,
    DcwmError,
    environment_problem,
    short,
)

console = Console()
err_console = Console(stderr=True)

F = TypeVar("F", bound=Callable[..., Any])

EXIT_BAD_INPUT = EXIT_USER_ERROR
# The output the running command writes, named by a disk-full message without a path (a ContextVar, not module
# state: each command invoked in process, e.g. by a test's CliRunner, sees only its own).
OUTPUT: ContextVar[object | None] = ContextVar("dcwm_output", default=None)


def note_output(path: object) -> None:
    """Name the output a command is about to write, for messages about a full or read-only disk."""
    OUTPUT.set(path)


def one_line(text: str) -> str:
    return " ".join(part.strip() for part in str(text).splitlines() if part.strip())


def print_error(message: str, label: str = "error:") -> None:
    err_console.print(Text.assemble((label, "bold red"), " ", one_line(message)), highlight=False, soft_wrap=True)


def traceback_log(exc: BaseException) -> str:
    """Write `exc`'s traceback to <cache>/errors/<time>-<pid>.log (else the temp folder); returns its path."""
    text = "".join(traceback.format_exception(type(exc), exc, exc.__traceback__))
    header = f"dcwm {' '.join(sys.argv[1:])}\n{datetime.now().isoformat()}\n\n"
    name = f"{datetime.now():%Y%m%d-%H%M%S}-{os.getpid()}.log"
    roots = [
        Path(os.environ.get("DCWM_CACHE") or Path.home() / ".cache" / "dcwm") / "errors",
        Path(tempfile.gettempdir()) / "dcwm-errors",
    ]
    for root in roots:
        try:
            root.mkdir(parents=True, exist_ok=True)
            (root / name).write_text(header + text)
            return str(root / name)
        except OSError:
            continue
    return "none written (no writable folder); set DCWM_TRACEBACK=1 to see it"


def report_error(exc: BaseException) -> int:
    """Print `exc` as one line on stderr and return the exit code it means (see the module's doc)."""
    if isinstance(exc, KeyboardInterrupt):
        err_console.print("interrupted: every finished episode/checkpoint is kept", highlight=False)
        return EXIT_INTERRUPTED
    if isinstance(exc, DcwmError):
        print_error(str(exc))
        return EXIT_USER_ERROR
    problem = environment_problem(exc, OUTPUT.get())
    if problem is not None:
        print_error(problem)
        return EXIT_USER_ERROR
    if isinstance(exc, MemoryError):
        print_error("out of memory: the data or the sizes asked for do not fit in this machine's memory")
        return EXIT_USER_ERROR
    if os.environ.get("DCWM_TRACEBACK"):
        traceback.print_exception(type(exc), exc, exc.__traceback__, file=sys.stderr)
    print_error(f"{type(exc).__name__}: {short(exc)} (details: {traceback_log(exc)})", label="internal error:")
    return EXIT_INTERNAL_ERROR


def user_errors(func: F) -> F:
    """Every failure of a command as one line on stderr with its exit code; click's own exits pass through."""

    @functools.wraps(func)
    def wrapper(*args: Any, **kwargs: Any) -> Any:
        token = OUTPUT.set(None)  # this command names its own output (note_output); the caller's is back after it
        try:
            return func(*args, **kwargs)
        except BaseException as exc:  # noqa: BLE001 - the one place every other failure becomes one line
            if _is_cli_exit(exc):
                raise
            raise typer.Exit(report_error(exc)) from None
        finally:
            OUTPUT.reset(token)

    return wrapper  # type: ignore[return-value]


def _is_cli_exit(exc: BaseException) -> bool:
    """typer/click's own ways out (an exit code, a usage error they print themselves): Typer vendors click, so its
    classes are not click's."""
    return isinstance(
        exc,
        typer.Exit | typer.Abort | SystemExit | click.exceptions.Exit | click.exceptions.Abort | click.ClickException,
    ) or type(exc).__module__.startswith(("typer.", "click."))


def guarded(app: Callable[[], Any]) -> None:
    """Run the CLI; whatever escapes a command (or happens outside one) is one line and an exit code."""
    try:
        app()
    except SystemExit:
        raise
    except BaseException as exc:  # noqa: BLE001
        sys.exit(report_error(exc))


def check_out_folder(path: Path | str | None, flag: str = "--out") -> None:
    """An output folder may exist, but not as a file."""
    if path is not None and Path(path).exists() and not Path(path).is_dir():
        raise DcwmError(f"{flag} {path} is a file, not a folder; give a folder")


def default_of(cls: type, name: str) -> str:
    """A dataclass field's default as `--help` shows it, read from the class so the default is written once."""
    import dataclasses

    f = next(f for f in dataclasses.fields(cls) if f.name == name)
    value = f.default_factory() if f.default_factory is not dataclasses.MISSING else f.default
    if isinstance(value, tuple):
        return ",".join(map(str, value)) or "none"
    return "none" if value is None else str(value)


def key_values(flag: str, items: list[str] | None) -> dict[str, str] | None:
    """['k=v', …] → {'k': 'v', …} (strings as given); None when the flag was not given."""
    if not items:
        return None
    out = {}
    for item in items:
        key, eq, value = item.partition("=")
        if not eq or not key.strip():
            raise DcwmError(f"{flag} {item!r}: give KEY=VALUE")
        out[key.strip()] = value.strip()
    return out


def split_list(text: str | None) -> tuple[str, ...]:
    """'a,b , c' → ('a', 'b', 'c')."""
    return tuple(s.strip() for s in (text or "").split(",") if s.strip())


def human_bytes(n: float) -> str:
    for unit in ("B", "KB", "MB", "GB"):
        if n < 1024 or unit == "GB":
            return f"{n:.0f} {unit}" if unit == "B" else f"{n:.1f} {unit}"
        n /= 1024
    return f"{n:.1f} GB"
