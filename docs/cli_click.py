"""The `dcwm` Typer app as a click command, the form mkdocs-click documents (docs/reference/cli.md).

A shim under docs/ so the library itself carries nothing for the docs build.
"""

from __future__ import annotations

import click
import typer.main

from dcwm_pipeline.cli.app import app

cli: click.Command = typer.main.get_command(app)
