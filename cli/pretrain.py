"""`dcwm pretrain`: offline world-model, critic and prior-policy training on logged datasets."""

from __future__ import annotations

import math
from typing import Any

from rich.progress import (
    BarColumn,
    MofNCompleteColumn,
    Progress,
    TextColumn,
    TimeElapsedColumn,
    TimeRemainingColumn,
)

from dcwm_pipeline.settings import PretrainConfig

from .common import check_out_folder, console, note_output
from .options import settings_command


@settings_command(PretrainConfig, "pretrain")
def pretrain_command(given: dict[str, Any]) -> None:
    """Pretrain encoder, FSQ codebook, dynamics, reward, critic ensemble and prior policy offline.

    Example: dcwm pretrain --dataset datasets/reach/reach-v3_scripted.hdf5 --out runs/reach

    Several tasks: dcwm pretrain --dataset datasets/reach.hdf5 --dataset datasets/push.hdf5 --out runs/two (each task
    an equal share of every batch; the checkpoint records its task vocabulary).
    """
    from dcwm_pipeline.training.offline import pretrain, pretrain_config

    check_out_folder(given.get("out"))
    note_output(given.get("out"))
    cfg = pretrain_config(**given)
    progress = Progress(
        TextColumn("[bold]pretrain"),
        BarColumn(),
        MofNCompleteColumn(),
        TextColumn("{task.fields[info]}"),
        TimeElapsedColumn(),
        TimeRemainingColumn(),
        console=console,
        disable=not console.is_terminal,
    )
    with progress:
        bar = progress.add_task("pretrain", total=None, info="")

        def on_step(step: int, total: int, metrics: dict[str, float]) -> None:
            ce, acc = metrics.get("consistency_loss", float("nan")), metrics.get("next_code_acc", float("nan"))
            info = f"CE {ce:.3f} acc {acc:.2f}"
            progress.update(bar, completed=step, total=total, info=info)

        result = pretrain(cfg, on_step)
    if result.complete:
        console.print(
            f"{result.run_dir} has done its {result.step} updates already: nothing to train (give a larger --steps to "
            "train on)",
            highlight=False,
        )
        return
    m = result.metrics
    prior = f" + {result.prior_steps} policy-only updates" if result.prior_steps else ""
    tasks = f" on {len(result.tasks)} tasks" if result.tasks else ""
    scores = [
        f"{label} {m[key]:{fmt}}"
        for label, key, fmt in (
            ("held-out next-code accuracy", "heldout_next_code_acc", ".3f"),
            ("reward MAE", "heldout_reward_mae", ".3f"),
            ("Q", "q_mean", ".1f"),
        )
        if math.isfinite(m.get(key, math.nan))
    ]
    console.print(
        f"pretrained {result.step} updates{prior} ({cfg.recipe} recipe){tasks} in {result.seconds:.0f} s → "
        f"{result.run_dir}/checkpoints/last\n{', '.join(scores) + '; ' if scores else ''}metrics in "
        f"{result.run_dir}/metrics.csv",
        highlight=False,
    )
    for task, h in (result.heldout_per_task or {}).items():
        console.print(
            f"  {task}: held-out next-code accuracy {h['heldout_next_code_acc']:.3f}, reward MAE "
            f"{h['heldout_reward_mae']:.3f}",
            highlight=False,
        )
