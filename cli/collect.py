"""`dcwm collect`: roll out a policy and log trajectories to HDF5, MCAP and/or LeRobot v3."""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

import numpy as np
from rich.progress import (
    BarColumn,
    MofNCompleteColumn,
    Progress,
    TextColumn,
    TimeElapsedColumn,
    TimeRemainingColumn,
)
from rich.table import Table

from dcwm_pipeline.collect import collect
from dcwm_pipeline.config import SEED_MAX
from dcwm_pipeline.data.summary import dataset_size
from dcwm_pipeline.errors import DcwmError
from dcwm_pipeline.settings import CollectConfig

from .common import check_out_folder, console, human_bytes, note_output
from .options import settings_command


@settings_command(CollectConfig, "collect")  # --set sets the agent on pretrain/finetune: one line naming the right flag
def collect_command(given: dict[str, Any]) -> None:
    """Roll out a policy and log its trajectories, one dataset per format.

    Example: dcwm collect --task mw/reach-v3 --policy scripted --episodes 50 --format hdf5,mcap --out datasets/reach
    """
    config = CollectConfig(**given)
    if config.seed + config.episodes - 1 > SEED_MAX:
        raise DcwmError(
            f"--seed {config.seed} + --episodes {config.episodes} passes the last seed {SEED_MAX} (episode i uses "
            "SEED+i)"
        )
    out = Path(config.out)
    check_out_folder(out)
    note_output(out)
    progress = Progress(
        TextColumn("[bold]{task.description}"),
        BarColumn(),
        MofNCompleteColumn(),
        TextColumn("{task.fields[rate]:>6.0f} steps/s"),
        TextColumn("success {task.fields[success]:>5.1%}"),
        TimeElapsedColumn(),
        TimeRemainingColumn(),
        console=console,
        disable=not console.is_terminal,
        transient=False,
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
        f"{result.episodes} episodes, {result.steps} steps, success_any {result.success_rate:.1%}, return "
        f"{returns.mean():.1f} ± {returns.std():.1f}, {result.steps / max(result.seconds, 1e-9):.0f} steps/s",
        highlight=False,
    )
