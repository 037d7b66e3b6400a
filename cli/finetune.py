"""`dcwm finetune`: online fine-tuning in MetaWorld with MPPI, replaying offline and online data."""

from __future__ import annotations

from typing import Any

from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn

from dcwm_pipeline.settings import FinetuneConfig

from .common import check_out_folder, console, err_console, note_output
from .options import settings_command


@settings_command(FinetuneConfig, "finetune")  # while training the planner is part of the agent: --plan names --set
def finetune_command(given: dict[str, Any]) -> None:
    """Fine-tune a pretrained agent online (or train one from scratch for comparison).

    Example: dcwm finetune --checkpoint runs/reach --task mw/reach-v3 --steps 20000 --out runs/reach-ft
    """
    from dcwm_pipeline.agent.checkpoint import read_checkpoint_info
    from dcwm_pipeline.envs import parse_env_id
    from dcwm_pipeline.training.online import finetune, finetune_config

    check_out_folder(given.get("out"))
    note_output(given.get("out"))
    checkpoint = given.get("checkpoint")
    info = read_checkpoint_info(checkpoint) if checkpoint else None  # read and checked once, passed down
    cfg = finetune_config(info, **given)
    if info is not None:
        trained_on = info.env_id
        task, trained = parse_env_id(cfg.task), parse_env_id(trained_on)
        if info.tasks is not None:
            if f"{task[0]}/{task[1]}" not in info.tasks:
                console.print(
                    f"{cfg.task} is not among the {len(info.tasks)} tasks of {cfg.checkpoint}: it starts from their "
                    "shared weights with a new task embedding "
                    f"({cfg.new_task_embedding}{' of the learned ones' if cfg.new_task_embedding == 'mean' else ''})",
                    highlight=False,
                    soft_wrap=True,
                )
        elif (
            task != trained and task[0] == trained[0] == "mw"
        ):  # MetaWorld tasks share sizes: nothing else would say it
            err_console.print(
                f"[yellow]warning:[/] {cfg.checkpoint} was pretrained on {trained_on}; fine-tuning it on {cfg.task} "
                "starts from another task's model",
                highlight=False,
                soft_wrap=True,
            )
    progress = Progress(
        TextColumn("[bold]finetune"),
        BarColumn(),
        TextColumn("{task.completed:.0f}/{task.total:.0f} env steps"),
        TextColumn("{task.fields[info]}"),
        TimeElapsedColumn(),
        TimeRemainingColumn(),
        console=console,
        disable=not console.is_terminal,
    )
    wins = {"n": 0, "episodes": 0}
    with progress:
        bar = progress.add_task("finetune", total=cfg.steps, info="")

        def on_episode(row: dict) -> None:
            wins["n"] += row["episode_success_any"]
            wins["episodes"] += 1
            progress.update(
                bar,
                completed=row["env_step"],
                info=f"{row['env_steps_per_s']:.1f} steps/s, return "
                f"{row['episode_return']:.0f}, success {wins['n'] / wins['episodes']:.0%}",
            )

        result = finetune(cfg, on_episode, info)
    if result["complete"]:
        console.print(
            f"{result['run_dir']} is complete: it ran {result['env_steps']} of --steps {cfg.steps} env steps; give a "
            "larger --steps to continue it",
            highlight=False,
            soft_wrap=True,
        )
        return
    last = result["last"]
    console.print(
        f"{result['env_steps']} env steps, {result['episodes']} episodes in {result['seconds']:.0f} s → "
        f"{result['run_dir']}/checkpoints/last\nlast evaluation: success_any "
        f"{last.get('eval_success_any', float('nan')):.0%}, success_final "
        f"{last.get('eval_success_final', float('nan')):.0%}; metrics in {result['run_dir']}/metrics.csv",
        highlight=False,
    )
