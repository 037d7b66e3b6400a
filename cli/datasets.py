"""`dcwm datasets …`: look inside and check datasets of any supported format."""

from __future__ import annotations

import json
from pathlib import Path

import typer
from rich.table import Table

from .common import console, err_console, human_bytes, user_errors
from dcwm_pipeline.data import open_dataset
from dcwm_pipeline.data.summary import summarize, validate

app = typer.Typer(help="Inspect and validate datasets (HDF5, MCAP).", no_args_is_help=True)


@app.command("inspect")
@user_errors
def inspect_command(
    path: Path = typer.Argument(..., help="An .hdf5 or .mcap dataset."),
    as_json: bool = typer.Option(False, "--json", help="Print the summary as JSON."),
    recover: bool = typer.Option(False, "--recover", help="Show the intact episodes of a file cut inside a record."),
) -> None:
    """Episodes, steps, success rate, returns, shapes and metadata of a dataset."""
    with open_dataset(path, recover=recover) as reader:
        s = summarize(reader)
    if as_json:
        print(json.dumps(s.to_dict(), indent=2))
        return
    table = Table(title=str(path), show_header=False)
    table.add_column("field", style="bold")
    table.add_column("value")
    md = s.metadata
    rows = [
        ("format", f"{s.format} ({human_bytes(s.size_bytes)})"),
        ("status", "complete" if s.complete else f"[yellow]interrupted[/]: {s.note}"),
        ("environment", f"{md['env_id']} (action repeat {md['action_repeat']}, {md['control_freq']:g} Hz, ≤ {md['max_episode_steps']} steps)"),
        ("policy", ", ".join(f"{k}={v}" for k, v in md["policy"].items())),
        ("episodes", str(s.episodes)),
        ("steps", f"{s.steps} (episode length {s.length_min}–{s.length_max})"),
        ("success", f"any {s.success_any:.1%}, final {s.success_final:.1%}" if md.get("has_success", True) else "n/a"),
        ("return", f"{s.return_mean:.2f} ± {s.return_std:.2f}"),
        ("observations", f"float32 {[ 'T+1', *s.observation_shape]}"),
        ("actions", f"float32 {['T', *s.action_shape]} in [-1, 1]"),
    ]
    rows += [(f"images/{cam}", f"uint8 {['T+1', *shape]}") for cam, shape in s.image_shapes.items()]
    rows += [("seed", str(md.get("seed"))), ("dcwm", f"{md['dcwm_version']} (schema {md['schema_version']})")]
    for field, value in rows:
        table.add_row(field, value)
    console.print(table)


@app.command("validate")
@user_errors
def validate_command(path: Path = typer.Argument(..., help="An .hdf5 or .mcap dataset.")) -> None:
    """Check every field: shapes, dtypes, finiteness, action range, episode boundaries, metadata agreement.

    Exit 0: valid (an interrupted dataset whose finished episodes are valid is reported, and valid).
    Exit 1: episodes with problems. Exit 2: the file cannot be read (corrupt, truncated or foreign).
    """
    with open_dataset(path) as reader:
        report = validate(reader)
    for warning in report.warnings:
        err_console.print(f"[yellow]warning:[/] {warning}", highlight=False, soft_wrap=True)
    if report.ok:
        console.print(f"[green]valid[/]: {path} — {report.episodes} episodes, {report.steps} steps", highlight=False)
        return
    for problem in report.problems[:20]:
        err_console.print(f"[red]invalid:[/] {problem}", highlight=False, soft_wrap=True)
    if len(report.problems) > 20:
        err_console.print(f"… and {len(report.problems) - 20} more problems", highlight=False)
    raise typer.Exit(1)
