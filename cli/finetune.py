"""`dcwm finetune`: online fine-tuning in MetaWorld with MPPI, replaying offline and online data."""

from __future__ import annotations

from pathlib import Path

import typer
from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn

from dcwm_pipeline.channels import parse_channel
from dcwm_pipeline.settings import SCRATCH_RECIPE, VIDEO_CAMERA, VIDEO_SIZE, FinetuneConfig

from .common import (
    check_out_folder,
    console,
    default_of,
    err_console,
    given,
    key_values,
    note_output,
    split_list,
    user_errors,
)


def _d(name: str) -> str:
    return default_of(FinetuneConfig, name)


@user_errors
def finetune_command(
    checkpoint: Path = typer.Option(None, "--checkpoint", "-c", help="Pretrained run folder, checkpoint folder or hf://USER/NAME\\[@REV] (an agent on the Hub)."),
    from_scratch: bool = typer.Option(None, "--from-scratch", help="Train the same agent with no checkpoint (random seed episodes)."),
    task: str = typer.Option(None, "--task", "-t", help="mw/<task> or dmc/<domain>-<task> (default: the checkpoint's task; "
                             "a multi-task checkpoint needs one: a task it learned, or a new one it then learns with a "
                             "new task embedding)."),
    recipe: str = typer.Option(None, "--recipe", help=f"Algorithm recipe (configs/recipe/) for --from-scratch (default: {SCRATCH_RECIPE}); "
                               "a checkpoint keeps the one it was pretrained with."),
    steps: int = typer.Option(None, "--steps", help=f"Online budget in env steps, action repeat included (default: {_d('steps')})."),
    preset: str = typer.Option(None, "--preset", help=f"Size preset for --from-scratch (default: {_d('preset')}); a checkpoint brings its own."),
    out: Path = typer.Option(None, "--out", "-o", help="Run folder (default runs/finetune/<timestamp>_<suite>-<task>_<finetune or scratch>_<seed>)."),
    seed: int = typer.Option(None, "--seed", help=f"Seed of the agent and of its data sampling (default: {_d('seed')})."),
    device: str = typer.Option(None, "--device", help=f"auto | cpu | cuda (default: {_d('device')})."),
    offline_ratio: float = typer.Option(None, "--offline-ratio", help=f"Share of each batch from the checkpoint's offline datasets (default: {_d('offline_ratio')})."),
    updates_per_step: int = typer.Option(None, "--updates-per-step", help=f"Gradient updates per agent step (default: {_d('updates_per_step')})."),
    act: str = typer.Option(None, "--act", help="What the agent acts with online and in its evaluations: mppi (plan with the "
                            "world model) or policy (the prior policy alone: no planning, to see what planning adds), recorded as its "
                            "`plan` setting, which evaluate and collect follow (default: the agent's own, mppi unless --set plan=false)."),
    seed_episodes: int = typer.Option(None, "--seed-episodes", help="Random episodes before learning, --from-scratch "
                                      f"(default: the recipe's, else {_d('seed_episodes')})."),
    eval_every: int = typer.Option(None, "--eval-every", help=f"Evaluate every K env steps, and at the end (default: {_d('eval_every')})."),
    eval_episodes: int = typer.Option(None, "--eval-episodes", help=f"Episodes per evaluation (default: {_d('eval_episodes')})."),
    eval_videos: int = typer.Option(None, "--eval-videos", help="Film the first K episodes of each evaluation: "
                                    f"<out>/videos/<env_step>/*.mp4 (camera {VIDEO_CAMERA}, {VIDEO_SIZE} px, as `evaluate "
                                    "--videos`), and with --logger wandb as W&B videos at that env step "
                                    f"(default: {_d('eval_videos')})."),
    eval_at_start: bool = typer.Option(None, "--eval-at-start/--no-eval-at-start", help="With --checkpoint: evaluate "
                                       "the pretrained agent before the first online step, the learning curve's point "
                                       f"at 0 env steps (training is the same either way) (default: {_d('eval_at_start')})."),
    checkpoint_every: int = typer.Option(None, "--checkpoint-every", help=f"Checkpoint (with the online buffer) every K env steps (default: {_d('checkpoint_every')})."),
    log_model_every: int = typer.Option(None, "--log-model-every", help="At the first evaluation after every K env steps, "
                                        "also write each episode's model log (<out>/model_logs/<env_step>/*.mcap; see "
                                        f"`evaluate --log-model`); 0: off (default: {_d('log_model_every')})."),
    record: Path = typer.Option(None, "--record", help="Also write the online episodes as a dataset (.hdf5 or .mcap)."),
    dataset: list[str] = typer.Option(None, "--dataset", "-d", help="Episodes of the task (any dataset format) mixed into "
                                      "the offline share of each batch beside the checkpoint's (few-shot); repeat for more."),
    new_task_embedding: str = typer.Option(None, "--new-task-embedding", help="A multi-task checkpoint and a task it has "
                                           "not learned: its new embedding starts at the mean of the learned ones or at a "
                                           f"random unit row from --seed: mean | random (default: {_d('new_task_embedding')})."),
    resume: bool = typer.Option(None, "--resume", help="Continue the run in --out from its last checkpoint."),
    overwrite: bool = typer.Option(None, "--overwrite", help="Replace an existing --out (and --record file)."),
    logger: str = typer.Option(None, "--logger", help="Where metrics go besides metrics.csv, comma-separated: "
                               f"tensorboard, wandb (csv alone: only metrics.csv) (default: {_d('loggers')})."),
    wandb_set: list[str] = typer.Option(None, "--wandb", help="A W&B run setting, KEY=VALUE: project, entity, group, name "
                                        "(else W&B's WANDB_* variables; project dcwm, name the run folder's). Offline "
                                        "unless logged in or WANDB_MODE says otherwise."),
    agent_set: list[str] = typer.Option(None, "--set", help="An agent setting, over the checkpoint's (or preset and recipe; "
                                        "planner keys included), e.g. --set explore_episodes=50."),
    env_set: list[str] = typer.Option(None, "--env", help="An environment protocol setting, over configs/env/ and the "
                                      "checkpoint's; recorded in the run's checkpoints, so evaluate and --resume use it. "
                                      "E.g. --env max_env_steps=500."),
    plan_set: list[str] = typer.Option(None, "--plan", hidden=True, help="Not an option here: names the right one."),
) -> None:
    """Fine-tune a pretrained agent online (or train one from scratch for comparison).

    Example: dcwm finetune --checkpoint runs/reach --task mw/reach-v3 --steps 20000 --out runs/reach-ft
    """
    from dcwm_pipeline.agent.checkpoint import read_checkpoint_info
    from dcwm_pipeline.envs import parse_env_id
    from dcwm_pipeline.training.online import finetune, finetune_config

    parse_channel("--plan", plan_set, "finetune")  # while training the planner is part of the agent: use --set
    check_out_folder(out)
    note_output(out)

    cfg = finetune_config(**given(task=task, checkpoint=str(checkpoint) if checkpoint else None, from_scratch=from_scratch,
                                  recipe=recipe, preset=preset, steps=steps, out=str(out) if out else None, seed=seed, device=device,
                                  offline_ratio=offline_ratio, updates_per_step=updates_per_step, act=act, seed_episodes=seed_episodes,
                                  eval_every=eval_every, eval_episodes=eval_episodes, eval_videos=eval_videos,
                                  eval_at_start=eval_at_start,
                                  checkpoint_every=checkpoint_every,
                                  log_model_every=log_model_every, record=str(record) if record else None, resume=resume, overwrite=overwrite,
                                  datasets=tuple(dataset) if dataset else None, new_task_embedding=new_task_embedding,
                                  overrides=parse_channel("--set", agent_set, "finetune"),
                                  loggers=split_list(logger) if logger else None, wandb=key_values("--wandb", wandb_set),
                                  env=parse_channel("--env", env_set, "finetune")))
    if cfg.checkpoint:
        info = read_checkpoint_info(cfg.checkpoint)
        trained_on = info.env_id
        task, trained = parse_env_id(cfg.task), parse_env_id(trained_on)
        if info.tasks is not None:
            if f"{task[0]}/{task[1]}" not in info.tasks:
                console.print(f"{cfg.task} is not among the {len(info.tasks)} tasks of {cfg.checkpoint}: it starts from "
                              f"their shared weights with a new task embedding ({cfg.new_task_embedding}"
                              f"{' of the learned ones' if cfg.new_task_embedding == 'mean' else ''})",
                              highlight=False, soft_wrap=True)
        elif task != trained and task[0] == trained[0] == "mw":  # MetaWorld tasks share sizes: nothing else would say it
            err_console.print(f"[yellow]warning:[/] {cfg.checkpoint} was pretrained on {trained_on}; fine-tuning it on "
                              f"{cfg.task} starts from another task's model", highlight=False, soft_wrap=True)
    progress = Progress(TextColumn("[bold]finetune"), BarColumn(), TextColumn("{task.completed:.0f}/{task.total:.0f} env steps"),
                        TextColumn("{task.fields[info]}"), TimeElapsedColumn(), TimeRemainingColumn(),
                        console=console, disable=not console.is_terminal)
    wins = {"n": 0, "episodes": 0}
    with progress:
        bar = progress.add_task("finetune", total=cfg.steps, info="")

        def on_episode(row: dict) -> None:
            wins["n"] += row["episode_success_any"]
            wins["episodes"] += 1
            progress.update(bar, completed=row["env_step"], info=f"{row['env_steps_per_s']:.1f} steps/s, return "
                            f"{row['episode_return']:.0f}, success {wins['n'] / wins['episodes']:.0%}")

        result = finetune(cfg, on_episode)
    if result["complete"]:
        console.print(f"{result['run_dir']} is complete: it ran {result['env_steps']} of --steps {cfg.steps} env steps; "
                      "give a larger --steps to continue it", highlight=False, soft_wrap=True)
        return
    last = result["last"]
    console.print(
        f"{result['env_steps']} env steps, {result['episodes']} episodes in {result['seconds']:.0f} s → {result['run_dir']}/checkpoints/last\n"
        f"last evaluation: success_any {last.get('eval_success_any', float('nan')):.0%}, "
        f"success_final {last.get('eval_success_final', float('nan')):.0%}; metrics in {result['run_dir']}/metrics.csv",
        highlight=False,
    )
