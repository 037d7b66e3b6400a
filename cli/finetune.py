"""`dcwm finetune`: online fine-tuning in MetaWorld with MPPI, replaying offline and online data."""

from __future__ import annotations

from pathlib import Path

import typer
from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn

from dcwm_pipeline.config import parse_overrides

from .common import check_out_folder, console, err_console, given, note_output, user_errors


@user_errors
def finetune_command(
    checkpoint: Path = typer.Option(None, "--checkpoint", "-c", help="Pretrained run folder or checkpoint folder."),
    from_scratch: bool = typer.Option(False, "--from-scratch", help="Train the same agent with no checkpoint (random seed episodes)."),
    task: str = typer.Option(None, "--task", "-t", help="mw/<task> or dmc/<domain>-<task> (default: the checkpoint's task)."),
    recipe: str = typer.Option(None, "--recipe", help="Algorithm recipe (configs/recipe/) for --from-scratch (default: paper); "
                               "a checkpoint keeps the one it was pretrained with."),
    steps: int = typer.Option(None, "--steps", help="Online budget in env steps, action repeat included (default: 20000)."),
    preset: str = typer.Option(None, "--preset", help="Size preset for --from-scratch (default: small); a checkpoint brings its own."),
    out: Path = typer.Option(None, "--out", "-o", help="Run folder (default runs/finetune/<timestamp>_<task>_<kind>_<seed>)."),
    seed: int = typer.Option(None, "--seed", help="Seed of the agent and of its data sampling (default: 0)."),
    device: str = typer.Option(None, "--device", help="auto | cpu | cuda (default: auto)."),
    offline_ratio: float = typer.Option(None, "--offline-ratio", help="Share of each batch from the checkpoint's offline datasets (default: 0.5)."),
    updates_per_step: int = typer.Option(None, "--updates-per-step", help="Gradient updates per agent step (default: 1)."),
    seed_episodes: int = typer.Option(None, "--seed-episodes", help="Random episodes before learning, --from-scratch "
                                      "(default: the recipe's; paper 10)."),
    eval_every: int = typer.Option(None, "--eval-every", help="Evaluate every K env steps, and at the end (default: 5000)."),
    eval_episodes: int = typer.Option(None, "--eval-episodes", help="Episodes per evaluation (default: 5)."),
    checkpoint_every: int = typer.Option(None, "--checkpoint-every", help="Checkpoint (with the online buffer) every K env steps (default: 5000)."),
    log_model_every: int = typer.Option(None, "--log-model-every", help="At the first evaluation after every K env steps, "
                                        "also write each episode's model log (<out>/model_logs/<env_step>/*.mcap; see "
                                        "`evaluate --log-model`). Default 0: off."),
    record: Path = typer.Option(None, "--record", help="Also write the online episodes as a dataset (.hdf5 or .mcap)."),
    resume: bool = typer.Option(False, "--resume", help="Continue the run in --out from its last checkpoint."),
    overwrite: bool = typer.Option(False, "--overwrite", help="Replace an existing --out (and --record file)."),
    agent_set: list[str] = typer.Option(None, "--set", help="Override an agent setting (wins over checkpoint and recipe), "
                                        "e.g. --set explore_episodes=50."),
) -> None:
    """Fine-tune a pretrained agent online (or train one from scratch for comparison).

    Example: dcwm finetune --checkpoint runs/reach --task mw/reach-v3 --steps 20000 --out runs/reach-ft
    """
    from dcwm_pipeline.envs import parse_env_id
    from dcwm_pipeline.training.checkpoint import read_checkpoint_info
    from dcwm_pipeline.training.online import finetune, finetune_config

    check_out_folder(out)
    note_output(out)

    cfg = finetune_config(**given(task=task, checkpoint=str(checkpoint) if checkpoint else None, from_scratch=from_scratch,
                                  recipe=recipe, preset=preset, steps=steps, out=str(out) if out else None, seed=seed, device=device,
                                  offline_ratio=offline_ratio, updates_per_step=updates_per_step, seed_episodes=seed_episodes,
                                  eval_every=eval_every, eval_episodes=eval_episodes, checkpoint_every=checkpoint_every,
                                  log_model_every=log_model_every, record=str(record) if record else None, resume=resume, overwrite=overwrite,
                                  overrides=parse_overrides(agent_set)))
    if cfg.checkpoint:
        trained_on = read_checkpoint_info(cfg.checkpoint).env_id
        task, trained = parse_env_id(cfg.task), parse_env_id(trained_on)
        if task != trained and task[0] == trained[0] == "mw":  # MetaWorld tasks share sizes: nothing else would say it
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
