"""What every command shares: consoles, the one-line error convention, small formatting helpers."""

from __future__ import annotations

import functools
from collections.abc import Callable
from typing import Any, TypeVar

import typer
from rich.console import Console

from dcwm_pipeline.errors import DcwmError

console = Console()
err_console = Console(stderr=True)

F = TypeVar("F", bound=Callable[..., Any])

EXIT_BAD_INPUT = 2


def user_errors(func: F) -> F:
    """Turn a DcwmError into `error: <message>` on stderr and exit code 2; bugs keep their traceback."""

    @functools.wraps(func)
    def wrapper(*args: Any, **kwargs: Any) -> Any:
        try:
            return func(*args, **kwargs)
        except DcwmError as exc:
            err_console.print(f"[bold red]error:[/] {exc}", highlight=False, soft_wrap=True)
            raise typer.Exit(EXIT_BAD_INPUT) from None
        except KeyboardInterrupt:
            err_console.print("interrupted: every finished episode/checkpoint is kept", highlight=False)
            raise typer.Exit(130) from None

    return wrapper  # type: ignore[return-value]


def given(**options: Any) -> dict[str, Any]:
    """The options a user gave (Typer default None means "not given"), so a command's dataclass and its recipe
    hold every default once."""
    return {k: v for k, v in options.items() if v is not None}


def split_list(text: str | None) -> tuple[str, ...]:
    """'a,b , c' → ('a', 'b', 'c')."""
    return tuple(s.strip() for s in (text or "").split(",") if s.strip())


def human_bytes(n: float) -> str:
    for unit in ("B", "KB", "MB", "GB"):
        if n < 1024 or unit == "GB":
            return f"{n:.0f} {unit}" if unit == "B" else f"{n:.1f} {unit}"
        n /= 1024
    return f"{n:.1f} GB"
