"""`dcwm agents …`: share trained agents on the Hugging Face Hub (as `dcwm datasets push/pull` shares datasets)."""

from __future__ import annotations

from pathlib import Path

import typer

from .common import console, user_errors

app = typer.Typer(
    help="Share trained agents: push a run's checkpoint with a model card; hf://USER/NAME works as --checkpoint.",
    no_args_is_help=True,
)


@app.command("push")
@user_errors
def push_command(
    run: Path = typer.Argument(..., help="A run folder (its last checkpoint) or a checkpoint folder."),
    repo_id: str = typer.Argument(..., help="USER/NAME of the Hub model repository (created if missing)."),
    evaluation: Path = typer.Option(
        None,
        "--eval",
        help="An evaluate run folder (its eval_info.json) that scored this "
        "checkpoint: its results go into the card and the upload.",
    ),
    private: bool = typer.Option(False, "--private", help="Create the repository as private."),
) -> None:
    """Upload a trained agent to the Hugging Face Hub: weights, optimiser state, state.json, config.yaml, a model card
    (task, recipe, preset, datasets with their sha256, the evaluation, the commands) and eval_info.json.

    Uses huggingface_hub's login (`hf auth login` or HF_TOKEN) and endpoint (HF_ENDPOINT). Then anyone can run
    `dcwm evaluate --checkpoint hf://USER/NAME` (or finetune, or collect --policy agent:hf://USER/NAME).

    Example: dcwm agents push runs/quickstart/finetune USER/dcwm-reach --eval runs/quickstart/evaluate
    """
    from dcwm_pipeline.agent.hub_push import push_agent

    result = push_agent(run, repo_id, private=private, evaluation=evaluation)
    removed = f", {len(result.deleted)} stale removed" if result.deleted else ""
    console.print(
        f"pushed {len(result.files)} files to {result.url} (commit {result.commit[:10]}{removed}); use it as "
        f"--checkpoint hf://{repo_id}",
        highlight=False,
    )


@app.command("pull")
@user_errors
def pull_command(
    name: str = typer.Argument(..., help="hf://USER/NAME[@REVISION] (or USER/NAME) of a Hub agent."),
) -> None:
    """Download a Hub agent into dcwm's cache (what --checkpoint hf://… does on first use) and print its folder.

    Example: dcwm agents pull hf://USER/dcwm-reach@main
    """
    from dcwm_pipeline.agent.checkpoint import resolve_checkpoint

    path = resolve_checkpoint(name if name.startswith("hf:") else f"hf://{name}")
    console.print(f"{name}: {path}", highlight=False)
