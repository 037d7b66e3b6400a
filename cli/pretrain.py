"""`dcwm pretrain`: offline world-model, critic and prior-policy training on logged datasets."""

from __future__ import annotations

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

from dcwm_pipeline.config import parse_overrides

from .common import check_out_folder, console, given, note_output, user_errors


@user_errors
def pretrain_command(
    dataset: list[str] = typer.Option(..., "--dataset", "-d", help="A dataset (.hdf5, .mcap, LeRobot or Minari folder); repeat for more."),
    recipe: str = typer.Option(None, "--recipe", help="Algorithm recipe from configs/recipe/ (default: offline-to-online; "
                               "paper = the published settings)."),
    preset: str = typer.Option(None, "--preset", help="Size preset from configs/agent/: small (CPU, default), paper (published), tiny."),
    steps: int = typer.Option(None, "--steps", help="Total gradient updates (a resumed run continues up to this) "
                              "(default: 40 passes over the training data, 1,000–10,000)."),
    out: Path = typer.Option(None, "--out", "-o", help="Run folder (default runs/pretrain/<timestamp>_<task>_<seed>)."),
    seed: int = typer.Option(None, "--seed", help="Seed of the agent and of its data sampling (default: 0)."),
    device: str = typer.Option(None, "--device", help="auto | cpu | cuda (default: auto)."),
    checkpoint_every: int = typer.Option(None, "--checkpoint-every", help="Checkpoint every K updates, and at the end (default: 1000)."),
    eval_every: int = typer.Option(None, "--eval-every", help="Held-out world-model evaluation every K updates (default: 250)."),
    log_every: int = typer.Option(None, "--log-every", help="Write a metrics.csv row every K updates (default: 50)."),
    resume: bool = typer.Option(False, "--resume", help="Continue the run in --out from its last checkpoint."),
    overwrite: bool = typer.Option(False, "--overwrite", help="Replace an existing --out."),
    agent_set: list[str] = typer.Option(None, "--set", help="Override an agent setting (it wins over preset and recipe), "
                                        "e.g. --set bc_alpha=0 or --set latent_dim=128."),
) -> None:
    """Pretrain encoder, FSQ codebook, dynamics, reward, critic ensemble and prior policy offline.

    Example: dcwm pretrain --dataset datasets/reach/reach-v3_scripted.hdf5 --out runs/reach
    """
    from dcwm_pipeline.training.offline import pretrain, pretrain_config

    check_out_folder(out)
    note_output(out)

    cfg = pretrain_config(**given(datasets=tuple(dataset), recipe=recipe, preset=preset, steps=steps, out=str(out) if out else None,
                                  seed=seed, device=device, checkpoint_every=checkpoint_every, log_every=log_every,
                                  eval_every=eval_every, resume=resume, overwrite=overwrite, overrides=parse_overrides(agent_set)))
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
    m = result.metrics
    prior = f" + {result.prior_steps} policy-only updates" if result.prior_steps else ""
    console.print(
        f"pretrained {result.step} updates{prior} ({cfg.recipe} recipe) in {result.seconds:.0f} s → {result.run_dir}/checkpoints/last\n"
        f"held-out next-code accuracy {m.get('heldout_next_code_acc', float('nan')):.3f}, "
        f"reward MAE {m.get('heldout_reward_mae', float('nan')):.3f}, Q {m.get('q_mean', float('nan')):.1f}; "
        f"metrics in {result.run_dir}/metrics.csv",
        highlight=False,
    )
