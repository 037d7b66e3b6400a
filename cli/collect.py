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

from dcwm_pipeline.channels import parse_channel
from dcwm_pipeline.collect import collect
from dcwm_pipeline.config import SEED_MAX
from dcwm_pipeline.data.summary import dataset_size
from dcwm_pipeline.errors import DcwmError
from dcwm_pipeline.settings import CollectConfig

from .common import (
    check_out_folder,
    console,
    default_of,
    given,
    human_bytes,
    note_output,
    split_list,
    user_errors,
)


def _d(name: str) -> str:
    return default_of(CollectConfig, name)


@user_errors
def collect_command(
    task: str = typer.Option(None, "--task", "-t", help=f"mw/<task> (50 MetaWorld v3 tasks) or dmc/<domain>-<task> (default: {_d('task')})."),
    policy: str = typer.Option(None, "--policy", "-p", help="random | scripted (MetaWorld experts) | agent:<run or checkpoint> "
                               f"(a trained agent, MPPI) (default: {_d('policy')})."),
    episodes: int = typer.Option(None, "--episodes", "-n", help=f"Number of episodes; episode i uses seed SEED+i (default: {_d('episodes')})."),
    seed: int = typer.Option(None, "--seed", help=f"Seed of the first episode (default: {_d('seed')})."),
    noise: float = typer.Option(None, "--noise", help=f"Gaussian action noise σ added to the policy, then clipped (default: {_d('noise')})."),
    epsilon: float = typer.Option(None, "--epsilon", help=f"Probability of a uniformly random action at each step (default: {_d('epsilon')})."),
    fmt: str = typer.Option(None, "--format", "-f", help="Comma-separated output formats: hdf5, mcap, lerobot (a LeRobot v3.0 folder "
                            f"<name>.lerobot), minari (a Minari dataset folder <name>-v0) (default: {_d('formats')})."),
    out: Path = typer.Option(None, "--out", "-o", help=f"Output folder; one file per format (default: {_d('out')})."),
    name: str = typer.Option(None, "--name", help="File stem (default <task>_<policy>[-n<σ>][-e<ε>])."),
    cameras: str = typer.Option(None, "--cameras", help=f"Comma-separated cameras to record, e.g. corner2 (default: {_d('cameras')})."),
    image_size: int = typer.Option(None, "--image-size", help=f"Square image size in pixels (default: {_d('image_size')})."),
    overwrite: bool = typer.Option(None, "--overwrite", help="Replace existing output files."),
    env_set: list[str] = typer.Option(None, "--env", help="An environment protocol setting, over configs/env/ (and an agent "
                                      "policy's checkpoint), e.g. --env action_repeat=1 --env max_env_steps=500."),
    plan_set: list[str] = typer.Option(None, "--plan", help="With --policy agent:…, plan with other MPPI settings than the "
                                       "checkpoint's, e.g. --plan mppi_trust_radius=0.2."),
    agent_set: list[str] = typer.Option(None, "--set", hidden=True, help="Not an option here: names the right one."),
) -> None:
    """Roll out a policy and log its trajectories, one dataset per format.

    Example: dcwm collect --task mw/reach-v3 --policy scripted --episodes 50 --format hdf5,mcap --out datasets/reach
    """
    parse_channel("--set", agent_set, "collect")  # --set sets the agent on pretrain/finetune: one line naming the right flag
    config = CollectConfig(**given(
        task=task, policy=policy, episodes=episodes, seed=seed, noise=noise, epsilon=epsilon,
        formats=split_list(fmt) if fmt is not None else None, out=str(out) if out is not None else None, name=name,
        cameras=split_list(cameras) if cameras is not None else None, image_size=image_size, overwrite=overwrite,
        env=parse_channel("--env", env_set, "collect"), planner=parse_channel("--plan", plan_set, "collect")))
    if config.seed + config.episodes - 1 > SEED_MAX:
        raise DcwmError(f"--seed {config.seed} + --episodes {config.episodes} passes the last seed {SEED_MAX} (episode i uses SEED+i)")
    out = Path(config.out)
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
        bar = progress.add_task(f"collect {config.task}", total=config.episodes, rate=0.0, success=0.0)

        def on_episode(i: int, episode) -> None:
            stats["steps"] += episode.length
            stats["success"] += episode.success_any
            rate = stats["steps"] / max(time.perf_counter() - start, 1e-9)
            progress.update(bar, advance=1, rate=rate, success=stats["success"] / (i + 1))

        result = collect(config, on_episode)

    table = Table(title=f"collected {result.episodes} episodes of {config.task} ({config.policy})")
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
