"""`dcwm datasets …`: look inside, check, convert, merge and share datasets of any supported format."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import typer
from rich.table import Table

from dcwm_pipeline.data import FORMATS, open_dataset
from dcwm_pipeline.data.cards import LICENSE
from dcwm_pipeline.data.summary import dataset_size, summarize, validate

from .common import check_out_folder, console, err_console, human_bytes, note_output, split_list, user_errors

app = typer.Typer(
    help="Inspect, validate, convert, merge and share datasets (HDF5, MCAP, LeRobot v3, hf://USER/NAME).",
    no_args_is_help=True,
)
DATASET_HELP = (
    "A dataset: an .hdf5 or .mcap file, a LeRobot v3.0 or Minari folder, or hf://USER/NAME[@REVISION] on the Hub."
)


@app.command("inspect")
@user_errors
def inspect_command(
    path: str = typer.Argument(..., help=DATASET_HELP),
    as_json: bool = typer.Option(False, "--json", help="Print the summary as JSON."),
    recover: bool = typer.Option(False, "--recover", help="Show the intact episodes of a file cut inside a record."),
) -> None:
    """Episodes, steps, success rate, returns, shapes and metadata of a dataset; of a model log (`evaluate
    --log-model`), also what the model predicted against what happened (surprise, next-code accuracy, reward error).

    It runs validate's checks but reads no image frame (sizes come from headers;
    pixels are left to validate). Data it finds invalid is still summarised,
    then one line `invalid: N problems …` follows on stderr; it exits 1.

    Example: dcwm datasets inspect datasets/reach/reach-v3_scripted.mcap --json
    """
    with open_dataset(path, recover=recover) as reader:
        s = summarize(reader)
    model = _model_summary(s.path) if s.format == "mcap" and s.valid else None
    if as_json:
        print(json.dumps({**s.to_dict(), **({"model": model} if model else {})}, indent=2))
        _invalid_exit(s.problems, path)
        return
    table = Table(title=str(path), show_header=False)
    table.add_column("field", style="bold")
    table.add_column("value")
    md = s.metadata
    rows = [
        ("format", f"{s.format} ({human_bytes(s.size_bytes)})"),
        (
            "status",
            ("complete" if s.complete else f"[yellow]interrupted[/]: {s.note}")
            + ("" if s.valid else f"; [red]invalid[/]: {len(s.problems)} problems"),
        ),
        (
            "environment",
            f"{md['env_id']} (action repeat {md['action_repeat']}, {md['control_freq']:g} Hz, ≤ "
            f"{md['max_episode_steps']} steps)",
        ),
        ("policy", ", ".join(f"{k}={v}" for k, v in md["policy"].items())),
        ("episodes", str(s.episodes)),
        ("steps", f"{s.steps} (episode length {s.length_min}–{s.length_max})"),
        ("success", f"any {s.success_any:.1%}, final {s.success_final:.1%}" if md.get("has_success", True) else "n/a"),
        (
            "return",
            f"{s.return_mean:.2f} ± {s.return_std:.2f}"
            + (f" ({s.nonfinite_returns} episode(s) with non-finite rewards left out)" if s.nonfinite_returns else ""),
        ),
        ("observations", f"float32 {['T+1', *s.observation_shape]}"),
        ("actions", f"float32 {['T', *s.action_shape]} in [-1, 1]"),
    ]
    rows += [(f"images/{cam}", f"uint8 {['T+1', *shape]}") for cam, shape in s.image_shapes.items()]
    rows += [("seed", str(md.get("seed"))), ("dcwm", f"{md['dcwm_version']} (schema {md['schema_version']})")]
    if model:
        rows += [
            ("model: surprise", f"{model['surprise_mean']:.3f} nats per code position (mean)"),
            (
                "model: next code",
                f"accuracy {model['next_code_acc']:.1%} one step, {_num(model['horizon_code_acc'], '.1%')} "
                f"{model['horizon']} steps ahead; codebook usage {model['codebook_usage']:.1%}",
            ),
            (
                "model: reward",
                f"MAE {model['reward_mae']:.3f}, corr(predicted, real) {_num(model['reward_corr'])}, moves against "
                f"the real one at {_num(model['reward_opposite_moves'], '.0%')} of its changes",
            ),
            ("model: value", f"corr(Q of the action, real return-to-go) {_num(model['value_corr'])}"),
        ]
        if "elite_std_mean" in model:
            rows.append(
                (
                    "model: planner",
                    f"elite spread {model['elite_std_mean']:.3f}"
                    + (
                        f", |chosen − prior| {model['chosen_minus_prior']:.3f}" if "chosen_minus_prior" in model else ""
                    ),
                )
            )
    for field, value in rows:
        table.add_row(field, value)
    console.print(table)
    _invalid_exit(s.problems, path)


def _invalid_exit(problems: list[str], path: str) -> None:
    """inspect's verdict on data validate would reject: one line naming the count and the first, then exit 1."""
    if not problems:
        return
    more = f" (first: {problems[0]})" if len(problems) > 1 else f": {problems[0]}"
    err_console.print(
        f"[red]invalid:[/] {len(problems)} problem{'s' if len(problems) > 1 else ''}{more}; dcwm datasets validate "
        f"{path} lists them",
        highlight=False,
        soft_wrap=True,
    )
    raise typer.Exit(1)


def _num(value: float | None, fmt: str = "+.2f") -> str:
    return "n/a" if value is None else format(value, fmt)


def _model_summary(path: Path) -> dict | None:
    """The summary of a model log's /model/* topics, or None for a plain dataset."""
    from dcwm_pipeline.agent.model_log import has_model_topics, read_model_log

    if not has_model_topics(path):
        return None
    log = read_model_log(path)
    summary = {k: (None if isinstance(v, float) and v != v else v) for k, v in log.summary().items()}  # NaN is not JSON
    return {**summary, "horizon": log.info.get("horizon")}


@app.command("validate")
@user_errors
def validate_command(path: str = typer.Argument(..., help=DATASET_HELP)) -> None:
    """Check every field: shapes, dtypes, finiteness, action range, episode boundaries, metadata agreement.

    Exit 0: valid (an interrupted dataset whose finished episodes are valid is reported, and valid).
    Exit 1: episodes with problems, or damaged since they were written. Exit 2: the file cannot be read
    (corrupt, truncated or foreign).

    Example: dcwm datasets validate datasets/reach/reach-v3_scripted.hdf5
    """
    with open_dataset(path, allow_damaged=True) as reader:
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


def _formats_help() -> str:
    return " | ".join(FORMATS)


@app.command("convert")
@user_errors
def convert_command(
    src: str = typer.Argument(..., help=DATASET_HELP),
    to: str = typer.Option(..., "--to", help=f"Output format: {_formats_help()}."),
    out: Path = typer.Option(
        ..., "--out", "-o", help="Output file (.hdf5/.mcap) or folder (lerobot; minari: <name>-v<version>)."
    ),
    overwrite: bool = typer.Option(
        False, "--overwrite", help="Replace an existing output (only once the new one is complete)."
    ),
    force: bool = typer.Option(
        False,
        "--force",
        help="Convert episodes that validate calls invalid (e.g. longer than "
        "max_episode_steps) as far as the output format holds them; the output is as invalid.",
    ),
) -> None:
    """Convert a dataset to another format, losslessly (arrays, images, metadata, config, per-episode info).

    Each episode is checked as validate checks it: one with problems stops the
    conversion (exit 2, no output is left) unless --force. Frames of another
    size than the metadata's are refused even then, before decoding.

    Example: dcwm datasets convert datasets/reach/reach-v3_scripted.hdf5 --to lerobot --out datasets/reach/reach.lerobot
    """
    from dcwm_pipeline.data.convert import convert_dataset

    note_output(out)
    result = convert_dataset(src, to, out, overwrite=overwrite, force=force)
    console.print(
        f"converted {result.episodes} episodes ({result.steps} steps) to {result.format} in {result.seconds:.1f} s: "
        f"{result.path} ({human_bytes(dataset_size(result.path))})",
        highlight=False,
    )


@app.command("merge")
@user_errors
def merge_command(
    sources: list[str] = typer.Argument(..., help="Two or more datasets of the same environment and protocol."),
    out: Path = typer.Option(
        ..., "--out", "-o", help="Output file (.hdf5/.mcap) or folder (lerobot; minari: <name>-v<version>)."
    ),
    to: str = typer.Option(
        None,
        "--to",
        help=f"Output format: {_formats_help()} (default: named by --out's suffix, else the first source's).",
    ),
    overwrite: bool = typer.Option(False, "--overwrite", help="Replace an existing output."),
    force: bool = typer.Option(
        False, "--force", help="Merge episodes that validate calls invalid; the output is as invalid."
    ),
) -> None:
    """Merge datasets into one: every episode of every source, in order (policies may differ).

    Each episode is checked as validate checks it: one with problems stops the
    merge (exit 2, no output is left) unless --force.

    Example: dcwm datasets merge reach/reach-v3_scripted.hdf5 reach/reach-v3_random.hdf5 --out reach/mixed.hdf5
    """
    from dcwm_pipeline.data.merge import merge_datasets

    result = merge_datasets(sources, out, to, overwrite=overwrite, force=force)
    console.print(
        f"merged {len(sources)} datasets: {result.episodes} episodes ({result.steps} steps) → {result.path} "
        f"({result.format}, {human_bytes(dataset_size(result.path))})",
        highlight=False,
    )


@app.command("stats")
@user_errors
def stats_command(
    path: str = typer.Argument(..., help=DATASET_HELP),
    out: Path = typer.Option(
        None, "--out", "-o", help="Folder for the PNG histograms (default <dataset>_stats next to it)."
    ),
    as_json: bool = typer.Option(False, "--json", help="Print the statistics as JSON."),
    overwrite: bool = typer.Option(False, "--overwrite", help="Replace existing histogram files."),
) -> None:
    """Per-feature mean/std/min/max, and episode-length and success histograms as PNG.

    Example: dcwm datasets stats datasets/reach/reach.lerobot --out datasets/reach/reach_stats
    """
    from dcwm_pipeline.data.hub import is_hub_path, parse_hub_path
    from dcwm_pipeline.data.stats import dataset_stats, plot_histograms
    from dcwm_pipeline.run_folder import already_exists

    if out is None:
        if is_hub_path(path):
            out = Path(f"{parse_hub_path(path)[0].split('/')[1]}_stats")
        else:
            local = Path(path)
            out = local.with_name(f"{local.stem}_stats")
    check_out_folder(out)
    note_output(out)
    existing = [p for p in (out / "episode_lengths.png", out / "success.png") if p.exists()]
    if existing and not overwrite:
        raise already_exists(existing[0])
    with open_dataset(path) as reader:
        stats = dataset_stats(reader)
        title = reader.metadata.env_id
    plots = plot_histograms(stats, out, title)
    if as_json:
        print(json.dumps({**stats.to_dict(), "plots": [str(p) for p in plots]}, indent=2))
        return
    table = Table(
        title=f"{path}: {len(stats.lengths)} episodes, {sum(stats.lengths)} steps "
        "(mean/std averaged over dimensions; --json for each)"
    )
    for column in ("feature", "dims", "mean", "std", "min", "max"):
        table.add_column(column, justify="left" if column == "feature" else "right")
    for name, f in stats.features.items():
        if not f["count"]:
            continue
        dims = len(f["mean"])
        if dims == 1:
            cells = [f"{f[k][0]:.4g}" for k in ("mean", "std", "min", "max")]
        else:  # one line per feature: mean and std averaged over dimensions, min and max over all; --json has each
            cells = [
                f"{np.mean(f['mean']):.4g}",
                f"{np.mean(f['std']):.4g}",
                f"{np.min(f['min']):.4g}",
                f"{np.max(f['max']):.4g}",
            ]
        table.add_row(name, str(dims), *cells)
    console.print(table)
    s_any = np.mean(stats.success_any) if stats.success_any else 0.0
    console.print(
        f"episode length {min(stats.lengths)}–{max(stats.lengths)}, success_any {s_any:.1%}; histograms: "
        f"{', '.join(str(p) for p in plots)}",
        highlight=False,
    )


@app.command("push")
@user_errors
def push_command(
    path: str = typer.Argument(..., help="A local dataset (HDF5/MCAP is converted to LeRobot v3.0 for the upload)."),
    repo_id: str = typer.Option(..., "--repo-id", help="USER/NAME of the Hub dataset repository (created if missing)."),
    private: bool = typer.Option(False, "--private", help="Create the repository as private."),
    include: str = typer.Option(
        None, "--include", help="Also upload these formats under dcwm/: hdf5, mcap (comma-separated)."
    ),
    license: str = typer.Option(None, "--license", help=f"License named in the dataset card (default: {LICENSE})."),
    force: bool = typer.Option(
        False, "--force", help="Push episodes that validate calls invalid; the shared dataset is as invalid."
    ),
) -> None:
    """Upload a dataset to the Hugging Face Hub: LeRobot v3.0 layout + dataset card, tagged v3.0.

    Each episode is checked as validate checks it first: one with problems stops
    the push (exit 2, nothing is uploaded) unless --force.

    Uses huggingface_hub's login (`hf auth login` or HF_TOKEN) and endpoint (HF_ENDPOINT).

    Example: dcwm datasets push datasets/reach/reach-v3_scripted.hdf5 --repo-id USER/reach-scripted --include hdf5
    """
    from dcwm_pipeline.data.hub_push import push

    result = push(path, repo_id, private=private, include=split_list(include), license=license, force=force)
    console.print(
        f"pushed {len(result.files)} files to {result.url} (commit {result.commit[:10]}, tag {result.tag})",
        highlight=False,
    )


@app.command("pull")
@user_errors
def pull_command(
    repo_id: str = typer.Argument(..., help="USER/NAME of a Hub dataset (hf://USER/NAME also accepted)."),
    out: Path = typer.Option(..., "--out", "-o", help="Folder to download into."),
    revision: str = typer.Option(None, "--revision", help="Branch, tag (e.g. v3.0) or commit; default main."),
    overwrite: bool = typer.Option(
        False, "--overwrite", help="Replace an existing folder (only once the download is complete)."
    ),
) -> None:
    """Download a dataset from the Hugging Face Hub and check that it is a LeRobot v3.0 dataset.

    Example: dcwm datasets pull USER/reach-scripted --revision v3.0 --out datasets/reach-scripted
    """
    from dcwm_pipeline.data.hub import is_hub_path, parse_hub_path, pull

    if is_hub_path(repo_id):
        repo_id, at = parse_hub_path(repo_id)
        revision = revision or at
    result = pull(repo_id, out, revision=revision, overwrite=overwrite)
    if not result.version_tag:
        err_console.print(
            f"[yellow]warning:[/] {repo_id} has no v3.0 tag (LeRobot looks datasets up by it)", highlight=False
        )
    console.print(
        f"pulled {result.repo_id}@{result.revision}: {result.files} files into {result.path}", highlight=False
    )
