"""`dcwm collect`: roll out a policy and log trajectories to HDF5, MCAP and/or LeRobot v3."""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import typer
from rich.progress import (
    BarColumn,
    MofNCompleteColumn,
    Progress,
    TextColumn,
    TimeElapsedColumn,
    TimeRemainingColumn,
)
from rich.table import Table

from dcwm_pipeline.collect import CollectConfig, collect
from dcwm_pipeline.config import SEED_MAX, check_values, parse_overrides
from dcwm_pipeline.data.summary import dataset_size
from dcwm_pipeline.errors import DcwmError

from .common import check_out_folder, console, human_bytes, note_output, split_list, user_errors


@user_errors
def collect_command(
    task: str = typer.Option("mw/reach-v3", "--task", "-t", help="mw/<task> (50 MetaWorld v3 tasks) or dmc/<domain>-<task>."),
    policy: str = typer.Option("scripted", "--policy", "-p", help="random | scripted (MetaWorld experts) | agent:<run or checkpoint> (a trained agent, MPPI)."),
    episodes: int = typer.Option(10, "--episodes", "-n", help="Number of episodes; episode i uses seed SEED+i."),
    seed: int = typer.Option(0, "--seed", help="Seed of the first episode."),
    noise: float = typer.Option(0.0, "--noise", help="Gaussian action noise σ added to the policy (then clipped)."),
    epsilon: float = typer.Option(0.0, "--epsilon", help="Probability of a uniformly random action at each step."),
    fmt: str = typer.Option("hdf5", "--format", "-f", help="Comma-separated output formats: hdf5, mcap, lerobot (a LeRobot v3.0 folder <name>.lerobot), "
                             "minari (a Minari dataset folder <name>-v0)."),
    out: Path = typer.Option(Path("datasets"), "--out", "-o", help="Output folder; one file per format."),
    name: str = typer.Option(None, "--name", help="File stem (default <task>_<policy>[-n<σ>][-e<ε>])."),
    cameras: str = typer.Option("", "--cameras", help="Comma-separated cameras to record, e.g. corner2 (default: none)."),
    image_size: int = typer.Option(128, "--image-size", help="Square image size in pixels."),
    overwrite: bool = typer.Option(False, "--overwrite", help="Replace existing output files."),
    env_set: list[str] = typer.Option(None, "--set", help="Override the environment protocol, e.g. --set action_repeat=1 (see configs/env/)."),
) -> None:
    """Roll out a policy and log its trajectories, one dataset per format.

    Example: dcwm collect --task mw/reach-v3 --policy scripted --episodes 50 --format hdf5,mcap --out datasets/reach
    """
    config = CollectConfig(
        task=task, policy=policy, episodes=episodes, seed=seed, noise=noise, epsilon=epsilon, formats=split_list(fmt),
        out=str(out), name=name, cameras=split_list(cameras), image_size=image_size, overwrite=overwrite,
        env=parse_overrides(env_set),
    )
    check_values(config)
    if seed + episodes - 1 > SEED_MAX:
        raise DcwmError(f"--seed {seed} + --episodes {episodes} passes the last seed {SEED_MAX} (episode i uses SEED+i)")
    check_out_folder(out)
    note_output(out)
    progress = Progress(
        TextColumn("[bold]{task.description}"), BarColumn(), MofNCompleteColumn(), TextColumn("{task.fields[rate]:>6.0f} steps/s"),
        TextColumn("success {task.fields[success]:>5.1%}"), TimeElapsedColumn(), TimeRemainingColumn(),
        console=console, disable=not console.is_terminal, transient=False,
    )
    stats = {"steps": 0, "success": 0}
    start = time.perf_counter()
    with progress:
        bar = progress.add_task(f"collect {task}", total=episodes, rate=0.0, success=0.0)

        def on_episode(i: int, episode) -> None:
            stats["steps"] += episode.length
            stats["success"] += episode.success_any
            rate = stats["steps"] / max(time.perf_counter() - start, 1e-9)
            progress.update(bar, advance=1, rate=rate, success=stats["success"] / (i + 1))

        result = collect(config, on_episode)

    table = Table(title=f"collected {result.episodes} episodes of {task} ({policy})")
    table.add_column("dataset", overflow="fold")
    table.add_column("size", justify="right")
    for path in result.paths:
        table.add_row(str(path), human_bytes(dataset_size(path)))
    console.print(table)
    returns = np.asarray(result.returns)
    console.print(
        f"{result.episodes} episodes, {result.steps} steps, success_any {result.success_rate:.1%}, "
        f"return {returns.mean():.1f} ± {returns.std():.1f}, {result.steps / max(result.seconds, 1e-9):.0f} steps/s",
        highlight=False,
    )
