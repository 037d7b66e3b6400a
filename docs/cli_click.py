"""The `dcwm` Typer app as a click command, the form mkdocs-click documents (docs/reference/cli.md).

A shim under docs/ so the library carries nothing for the docs build. Help strings are written for a terminal: Typer
renders their rich markup (`\\[` is a literal bracket there), and the descriptions mkdocs-click puts into Markdown
would lose `<task>` as an HTML tag and turn `*.mp4 … *.png` into emphasis; so each is rendered as the terminal
shows it, then made literal Markdown. Typer vendors click (typer 0.29: `typer._click`), whose option classes
mkdocs-click's table style does not recognise; the plain style (what `--help` prints) works.
"""

from __future__ import annotations

import re
from typing import Any

import typer.main
from dcwm_pipeline.cli.app import app
from rich.errors import MarkupError
from rich.markup import render


def _as_terminal_shows(text: str) -> str:
    """The help text without its rich markup, as `dcwm --help` prints it."""
    try:
        return render(text).plain
    except MarkupError:  # not markup after all (a stray "[/…]"): shown as written
        return text


def _literal_markdown(text: str) -> str:
    """Text that Markdown shows as written; `code spans` stay code."""
    parts = re.split(r"(`[^`]*`)", text)
    return "".join(
        part if part.startswith("`") else part.replace("&", "&amp;").replace("<", "&lt;").replace("*", r"\*")
        for part in parts
    )


def _for_docs(command: Any) -> Any:
    for name in ("help", "short_help"):
        if getattr(command, name, None):
            setattr(command, name, _literal_markdown(_as_terminal_shows(getattr(command, name))))
    for param in command.params:
        if getattr(param, "help", None):  # options land in a ```text block: plain text, no escaping
            param.help = _as_terminal_shows(param.help)
    for sub in getattr(command, "commands", {}).values():
        _for_docs(sub)
    return command


cli = _for_docs(typer.main.get_command(app))  # get_command builds a fresh tree: the app itself is untouched
