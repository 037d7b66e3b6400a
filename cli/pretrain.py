"""`dcwm pretrain`: offline world-model, critic and prior-policy training on logged datasets."""

from __future__ import annotations

import math
from pathlib import Path

import typer
from rich.progress import (
    BarColumn,
    MofNCompleteColumn,
    Progress,
    TextColumn,
    TimeElapsedColumn,
    TimeRemainingColumn,
)

from dcwm_pipeline.channels import parse_channel
from dcwm_pipeline.settings import PretrainConfig

from .common import (
    check_out_folder,
    console,
    default_of,
    given,
    key_values,
    note_output,
    split_list,
    user_errors,
)


def _d(name: str) -> str:
    return default_of(PretrainConfig, name)


@user_errors
def pretrain_command(
    dataset: list[str] = typer.Option(..., "--dataset", "-d", help="A dataset (.hdf5, .mcap, LeRobot or Minari folder); repeat for "
                                      "more. Datasets of several tasks (of one observation and action size) train one "
                                      "agent for all of them, conditioned on a learned task embedding."),
    recipe: str = typer.Option(None, "--recipe", help=f"Algorithm recipe from configs/recipe/ (default: {_d('recipe')}; "
                               "paper = the published settings)."),
    preset: str = typer.Option(None, "--preset", help="Size preset from configs/agent/: small (for CPUs), paper (published), "
                               f"tiny (default: {_d('preset')})."),
    steps: int = typer.Option(None, "--steps", help="Total gradient updates (a resumed run continues up to this) "
                              f"(default: {_d('epochs')} passes over the training data, within {_d('min_steps')}–{_d('max_steps')})."),
    prior_steps: int = typer.Option(None, "--prior-steps", help="Prior-policy-only updates after the model's (0: none) "
                                    "(default: the recipe's prior_epochs passes over the training data, at least its prior_min_steps)."),
    out: Path = typer.Option(None, "--out", "-o", help="Run folder (default runs/pretrain/<timestamp>_<suite>-<task>_<preset>_<seed>)."),
    seed: int = typer.Option(None, "--seed", help=f"Seed of the agent and of its data sampling (default: {_d('seed')})."),
    device: str = typer.Option(None, "--device", help=f"auto | cpu | cuda (default: {_d('device')})."),
    checkpoint_every: int = typer.Option(None, "--checkpoint-every", help=f"Checkpoint every K updates, and at the end (default: {_d('checkpoint_every')})."),
    eval_every: int = typer.Option(None, "--eval-every", help=f"Held-out world-model evaluation every K updates (default: {_d('eval_every')})."),
    log_every: int = typer.Option(None, "--log-every", help=f"Write a metrics.csv row every K updates (default: {_d('log_every')})."),
    task_sampling: str = typer.Option(None, "--task-sampling", help="Several tasks: balanced (each an equal share of every "
                                      "batch) or proportional (by its share of the data) "
                                      f"(default: {_d('task_sampling')})."),
    task_dim: int = typer.Option(None, "--task-dim", help=f"Several tasks: the task embedding's size (default: {_d('task_dim')})."),
    resume: bool = typer.Option(None, "--resume", help="Continue the run in --out from its last checkpoint."),
    overwrite: bool = typer.Option(None, "--overwrite", help="Replace an existing --out."),
    logger: str = typer.Option(None, "--logger", help="Where metrics go besides metrics.csv, comma-separated: "
                               f"tensorboard, wandb (csv alone: only metrics.csv) (default: {_d('loggers')})."),
    wandb_set: list[str] = typer.Option(None, "--wandb", help="A W&B run setting, KEY=VALUE: project, entity, group, name "
                                        "(else W&B's WANDB_* variables; project dcwm, name the run folder's). Offline "
                                        "unless logged in or WANDB_MODE says otherwise."),
    agent_set: list[str] = typer.Option(None, "--set", help="An agent setting, over the preset and the recipe (planner keys "
                                        "included: what the run trains and acts with), e.g. --set bc_alpha=0 --set latent_dim=128."),
    env_set: list[str] = typer.Option(None, "--env", hidden=True, help="Not an option here: names the right one."),
    plan_set: list[str] = typer.Option(None, "--plan", hidden=True, help="Not an option here: names the right one."),
) -> None:
    """Pretrain encoder, FSQ codebook, dynamics, reward, critic ensemble and prior policy offline.

    Example: dcwm pretrain --dataset datasets/reach/reach-v3_scripted.hdf5 --out runs/reach

    Several tasks: dcwm pretrain --dataset datasets/reach.hdf5 --dataset datasets/push.hdf5 --out runs/two (each task
    an equal share of every batch; the checkpoint records its task vocabulary).
    """
    from dcwm_pipeline.training.offline import pretrain, pretrain_config

    parse_channel("--env", env_set, "pretrain")  # the datasets set the protocol: one line saying so
    parse_channel("--plan", plan_set, "pretrain")  # while training the planner is part of the agent: use --set
    check_out_folder(out)
    note_output(out)

    cfg = pretrain_config(**given(datasets=tuple(dataset), recipe=recipe, preset=preset, steps=steps, prior_steps=prior_steps, out=str(out) if out else None,
                                  seed=seed, device=device, checkpoint_every=checkpoint_every, log_every=log_every,
                                  eval_every=eval_every, task_sampling=task_sampling, task_dim=task_dim, resume=resume, overwrite=overwrite,
                                  overrides=parse_channel("--set", agent_set, "pretrain"),
                                  loggers=split_list(logger) if logger else None, wandb=key_values("--wandb", wandb_set)))
    progress = Progress(
        TextColumn("[bold]pretrain"), BarColumn(), MofNCompleteColumn(), TextColumn("{task.fields[info]}"),
        TimeElapsedColumn(), TimeRemainingColumn(), console=console, disable=not console.is_terminal,
    )
    with progress:
        bar = progress.add_task("pretrain", total=None, info="")

        def on_step(step: int, total: int, metrics: dict[str, float]) -> None:
            info = f"CE {metrics.get('consistency_loss', float('nan')):.3f} acc {metrics.get('next_code_acc', float('nan')):.2f}"
            progress.update(bar, completed=step, total=total, info=info)

        result = pretrain(cfg, on_step)
    if result.complete:
        console.print(f"{result.run_dir} has done its {result.step} updates already: nothing to train "
                      f"(give a larger --steps to train on)", highlight=False)
        return
    m = result.metrics
    prior = f" + {result.prior_steps} policy-only updates" if result.prior_steps else ""
    tasks = f" on {len(result.tasks)} tasks" if result.tasks else ""
    scores = [f"{label} {m[key]:{fmt}}" for label, key, fmt in (("held-out next-code accuracy", "heldout_next_code_acc", ".3f"),
              ("reward MAE", "heldout_reward_mae", ".3f"), ("Q", "q_mean", ".1f")) if math.isfinite(m.get(key, math.nan))]
    console.print(
        f"pretrained {result.step} updates{prior} ({cfg.recipe} recipe){tasks} in {result.seconds:.0f} s → {result.run_dir}/checkpoints/last\n"
        f"{', '.join(scores) + '; ' if scores else ''}metrics in {result.run_dir}/metrics.csv",
        highlight=False,
    )
    for task, h in (result.heldout_per_task or {}).items():
        console.print(f"  {task}: held-out next-code accuracy {h['heldout_next_code_acc']:.3f}, reward MAE "
                      f"{h['heldout_reward_mae']:.3f}", highlight=False)
