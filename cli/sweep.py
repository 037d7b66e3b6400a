"""`dcwm sweep`: tasks × seeds × stages on Ray, with a live view and one report; `dcwm sweep report DIR` again later."""

from __future__ import annotations

import math
from contextlib import ExitStack
from pathlib import Path
from typing import TYPE_CHECKING

import typer
from rich.live import Live
from rich.table import Table

from dcwm_pipeline import run_folder
from dcwm_pipeline.config import parse_overrides
from dcwm_pipeline.sweep.spec import SweepSpec

from .common import console, default_of, split_list, user_errors

if TYPE_CHECKING:
    from dcwm_pipeline.sweep.report import SweepReport
    from dcwm_pipeline.sweep.runner import SweepRun

app = typer.Typer(
    help="Run tasks × seeds × stages as a grid of Ray tasks (local cores, or a cluster with --address); resumable.\n\n"
    "Example: dcwm sweep --tasks mw/reach-v3,mw/push-v3 --seeds 0,1,2 --out runs/sweep/two\n\nExample: dcwm sweep "
    "--file configs/sweep/offline-to-online.yaml --out runs/sweep/o2o\n\nExample: dcwm sweep --tasks mw/reach-v3 "
    "--seeds 0,1 --stages finetune,evaluate --checkpoint hf://USER/NAME --out runs/sweep/from-agent\n\nThen: dcwm "
    "sweep report runs/sweep/two",
    invoke_without_command=True,
    no_args_is_help=True,
    subcommand_metavar="[report FOLDER]",
)


def _fmt(x: float | None, pct: bool = True) -> str:
    if x is None or (isinstance(x, float) and math.isnan(x)):
        return "–"
    return f"{x:.0%}" if pct else f"{x:.0f}"


def _progress_table(run: SweepRun) -> Table:
    """Jobs per stage and state, and the ETA: the live view."""
    from dcwm_pipeline.sweep.runner import STATES
    from dcwm_pipeline.sweep.spec import STAGES

    table = Table(title=f"sweep {run.out}", title_justify="left")
    table.add_column("stage")
    for s in STATES:
        table.add_column(s, justify="right")
    for stage in STAGES:
        jobs = [j for j in run.jobs if j.job.stage == stage]
        if jobs:
            table.add_row(stage, *[str(sum(j.state == s for j in jobs)) or "" for s in STATES])
    eta = run.eta_seconds()
    table.caption = f"{len(run.jobs)} jobs on {run.workers} CPUs · ETA " + (
        "?" if eta is None else f"{eta / 60:.1f} min"
    )
    return table


def print_report(report: SweepReport) -> None:
    """The report as a table on the console, then the mean over tasks, what is missing, and the files."""
    steps = report.eval_steps
    table = Table(title=f"sweep report: {report.out}", title_justify="left")
    table.add_column("task", overflow="fold")
    for col in ("seeds", "success\nany", "success\nfinal", *[f"return\n@{s:,}" for s in steps], "final\nreturn", "min"):
        table.add_column(col, justify="right")
    for r in [*report.rows, report.mean]:
        table.add_row(
            r["task"],
            str(r["seeds"]),
            _fmt(r["success_any"]),
            _fmt(r["success_final"]),
            *[_fmt(r[f"return@{s}"], pct=False) for s in steps],
            _fmt(r["final_return"], pct=False),
            f"{r['minutes']:.1f}",
            end_section=r is report.rows[-1],
        )
    console.print(table)
    lo, hi = report.ci95["success_any"]
    if math.isnan(report.mean["success_any"]):
        console.print("no success rates yet: they come from the finetune and evaluate stages", highlight=False)
    else:
        scored = sum(1 for r in report.rows if r["scored_seeds"])
        console.print(
            f"mean over {scored} scored task{'s' * (scored != 1)}: success_any {_fmt(report.mean['success_any'])} "
            f"(95% CI {_fmt(lo)}–{_fmt(hi)}), IQM {_fmt(report.iqm['success_any'])}; success_final "
            f"{_fmt(report.mean['success_final'])}, IQM {_fmt(report.iqm['success_final'])}",
            highlight=False,
        )
    if report.arms is not None:
        print_arms(report)
    if report.missing:
        console.print(f"{len(report.missing)} job(s) not finished, e.g. {report.missing[0]}", highlight=False)
    if report.files:
        console.print("report: " + ", ".join(str(p) for p in report.files), highlight=False)


def print_arms(report: SweepReport) -> None:
    """Each arm's success_any / success_final per task, then the mean, rliable's IQM and P(default arm > this arm)."""
    a = report.arms
    table = Table(
        title="arms: success_any / success_final (return) (bc: the offline prior policy; offline: MPPI before any "
        "online step)",
        title_justify="left",
    )
    table.add_column("task", overflow="fold")
    for name in a.names:
        table.add_column(name, justify="right")

    def pair(values: dict, name: str, chance: bool = False) -> str:
        ret = values.get(f"{name}.final_return")
        ret = "" if ret is None or (isinstance(ret, float) and math.isnan(ret)) else f" ({_fmt(ret, pct=chance)})"
        return f"{_fmt(values.get(f'{name}.success_any'))} / {_fmt(values.get(f'{name}.success_final'))}{ret}"

    for r in a.rows:
        table.add_row(r["task"], *[pair(r, n) for n in a.names], end_section=r is a.rows[-1])
    table.add_row("mean", *[pair(a.mean, n) for n in a.names])
    table.add_row("IQM", *[pair(a.iqm, n) for n in a.names])
    table.add_row(
        "P(default > arm)",
        *[pair(a.improvement, n, chance=True) if f"{n}.success_any" in a.improvement else "" for n in a.names],
    )
    console.print(table)
    if a.minutes:
        console.print(
            "job core-minutes over the tasks: " + " · ".join(f"{k} {v:,.1f}" for k, v in a.minutes.items()),
            highlight=False,
        )


@app.callback()
@user_errors
def sweep_command(
    ctx: typer.Context,
    file: Path = typer.Option(
        None,
        "--file",
        "-f",
        help="Sweep file (YAML: tasks, seeds, stages, recipe, preset, retries, "
        "arms, checkpoint, and per-stage options; see configs/sweep/). Flags win over it.",
    ),
    tasks: str = typer.Option(
        None,
        "--tasks",
        "-t",
        help="Comma-separated task ids and task sets: mw/reach-v3, dmc/walker-walk, "
        "mt10, mt50 (= all), ml10-train, ml10-test, ml45-train, ml45-test.",
    ),
    seeds: str = typer.Option(
        None, "--seeds", help=f"Comma-separated seeds (default: {default_of(SweepSpec, 'seeds')})."
    ),
    stages: str = typer.Option(
        None,
        "--stages",
        help=f"Comma-separated stages, run in chain order (default: {default_of(SweepSpec, 'stages')}).",
    ),
    out: Path = typer.Option(
        None, "--out", "-o", help="Sweep folder: <out>/<task>/<seed>/<stage>/; a re-run skips finished jobs."
    ),
    workers: int = typer.Option(
        None, "--workers", "-w", help="CPUs of the local Ray, one job each (default: all cores)."
    ),
    address: str = typer.Option(
        None,
        "--address",
        help="Join a running Ray cluster instead of starting one: HOST:6379 "
        "(`ray start --head`), auto, or ray://HOST:10001 (Ray Client).",
    ),
    checkpoint: str = typer.Option(
        None,
        "--checkpoint",
        "-c",
        help="Start from this agent instead of a pretrain stage: a run "
        "folder, a checkpoint folder or hf://USER/NAME\\[@REVISION] (downloaded once, before any job starts). Every "
        "arm's finetune jobs fine-tune it (a from-scratch arm's aside); an evaluate with no finetune before it "
        "evaluates it. E.g. --stages finetune,evaluate.",
    ),
    recipe: str = typer.Option(None, "--recipe", help="Recipe of pretrain (and of a from-scratch finetune)."),
    preset: str = typer.Option(None, "--preset", help="Size preset of pretrain (and of a from-scratch finetune)."),
    arms: str = typer.Option(
        None,
        "--arms",
        help="Ways from the same data and seeds to an evaluated agent, compared in the "
        "report: ablation (= default,offline,prior-only,default-policy,scratch), peers (= default,bc,rlpd,iql,calql) "
        "or a comma-separated list of them. default: fine-tune the pretrained agent as the defaults do; offline: "
        "evaluate it before any online step (MPPI; its prior-policy row is behaviour cloning); bc: behaviour cloning "
        "alone (the pretrained agent's prior policy, no plans: the cheap way to add seeds to it); prior-only: "
        "fine-tune and act with the prior policy, no planning; default-policy: the default arm's fine-tuned agent "
        "acting with its prior policy alone (the same weights without plans, seconds a task); scratch: train from "
        "scratch (recipe paper) for the same online budget; rlpd, rlpd-utd20, iql, calql: model-free peers (RLPD's "
        "SAC on Stable-Baselines3, IQL and Cal-QL on d3rlpy) trained from the collect stage's files for the same "
        "online budget. A sweep file's `arms:` may define others, which --arms picks by name too.",
    ),
    retries: int = typer.Option(
        None,
        "--retries",
        help=f"Runs again a failed or killed job this many times (default: {default_of(SweepSpec, 'retries')}).",
    ),
    sweep_set: list[str] = typer.Option(
        None,
        "--set",
        help="A key of the sweep file, STAGE.KEY=VALUE (a stage's `overrides`, "
        "`env` and `planner` are what --set, --env and --plan set): e.g. --set finetune.steps=5000 --set "
        "pretrain.overrides.bc_alpha=0 --set finetune.env.max_env_steps=500.",
    ),
) -> None:
    """Run a sweep: every (task, seed, stage) is one Ray task at one CPU and one torch thread."""
    if ctx.invoked_subcommand is not None:
        return
    from dcwm_pipeline.errors import DcwmError
    from dcwm_pipeline.sweep.runner import run_sweep
    from dcwm_pipeline.sweep.spec import load_spec

    if out is None:
        raise DcwmError("--out is required: the sweep folder (e.g. runs/sweep/NAME)")
    if workers is not None and workers < 1:
        raise DcwmError(f"--workers must be ≥ 1, got {workers}")
    flags = {
        k: v
        for k, v in {
            "tasks": split_list(tasks) if tasks else None,
            "seeds": split_list(seeds) if seeds else None,
            "stages": split_list(stages) if stages else None,
            "recipe": recipe,
            "preset": preset,
            "retries": retries,
            "arms": arms,
            "checkpoint": checkpoint,
        }.items()
        if v is not None
    }
    if file is None and "tasks" not in flags:
        raise DcwmError("give --tasks (e.g. mw/reach-v3,mw/push-v3 or mt10) or --file SWEEP.yaml")
    spec = load_spec(file, {**parse_overrides(sweep_set), **flags}, out)

    seen: dict[str, str] = {}
    live = Live(console=console, refresh_per_second=2, transient=False) if console.is_terminal else None

    def on_update(run: SweepRun) -> None:
        if live is not None:
            live.update(_progress_table(run))
            return
        for j in run.jobs:  # not a terminal: one line per finished job
            if j.state != seen.get(j.job.key) and j.state in ("done", "failed", "blocked"):
                secs = f" in {j.record['seconds']:.0f} s" if j.record else ""
                why = f": {j.error}" + (f" (log: {j.log})" if j.log else "") if j.error else ""
                console.print(f"{j.state} {j.job.key}{secs}{why}", highlight=False, soft_wrap=True)
            seen[j.job.key] = j.state

    with ExitStack() as held:  # the sweep folder's claim, until the report is written (run_sweep's own nests in it)
        run_folder.claimed(out, "sweep", held)
        if live is not None:
            with live:
                run = run_sweep(spec, out, workers, address, on_update)
        else:
            run = run_sweep(spec, out, workers, address, on_update)
        _finish(run, out, live is not None)


def _finish(run: SweepRun, out: Path, live: bool) -> None:
    """The sweep's closing lines and its report; exit 1 where jobs failed."""
    from dcwm_pipeline.sweep.report import build_report, write_report

    console.print(
        f"{len(run.jobs)} jobs in {run.seconds:.0f} s: {run.count('done')} run, {run.count('skipped')} already done, "
        f"{run.count('failed')} failed, {run.count('blocked')} not started (upstream failed)",
        highlight=False,
    )
    if run.blind_nodes:
        console.print(
            f"{len(run.blind_nodes)} node(s) do not see {out} (first: {run.blind_nodes[0]}): their results came back "
            "inside the jobs' records and were written here",
            highlight=False,
        )
    for j in run.failed if live else []:  # without a terminal each was printed when it failed
        console.print(f"[red]failed[/] {j.job.key}: {j.error} (log: {j.log})", highlight=False, soft_wrap=True)
    if run.count("done") + run.count("skipped"):
        print_report(write_report(build_report(run.out)))
    if run.failed or run.count("blocked"):
        raise typer.Exit(1)  # some jobs failed: exit 1, like `datasets validate` with problems


@app.command("report")
@user_errors
def report_command(
    folder: Path = typer.Argument(..., help="A sweep folder (--out of `dcwm sweep`)."),
    against: list[Path] = typer.Option(
        None,
        "--against",
        metavar="FOLDER",
        help="Another sweep folder of the same tasks and seeds (repeatable): "
        "its arms join the arms table as ARM@FOLDER-NAME, with P(default > each) and the core-minutes behind each; "
        "written to FOLDER/report/against-NAME/.",
    ),
) -> None:
    """Table per task, mean over tasks (bootstrap 95% CI, IQM), report/summary.csv, report.png and (with arms)
    tasks.png, from finished jobs.

    Example: dcwm sweep report runs/sweep/two

    Example: dcwm sweep report runs/sweep/mt10 --against runs/sweep/mt10-single
    """
    from dcwm_pipeline.sweep.report import build_report, write_report

    print_report(write_report(build_report(folder, against or ())))
