"""`dcwm evaluate`: success rates, returns, videos and plots for a checkpoint or a reference policy."""

from __future__ import annotations

from pathlib import Path

import typer
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

from dcwm_pipeline.channels import parse_channel
from dcwm_pipeline.settings import EvaluateConfig

from .common import check_out_folder, console, default_of, given, note_output, split_list, user_errors


def _d(name: str) -> str:
    return default_of(EvaluateConfig, name)


@user_errors
def evaluate_command(
    checkpoint: Path = typer.Option(None, "--checkpoint", "-c", help="A run folder (its last checkpoint), a checkpoint folder, hf://USER/NAME\\[@REV] (an agent on the Hub) or a peer's run folder."),
    policy: str = typer.Option(None, "--policy", help="Evaluate a reference policy instead: scripted | random."),
    task: str = typer.Option(None, "--task", "-t", help="mw/<task> or dmc/<domain>-<task> (default: the checkpoint's task)."),
    tasks: str = typer.Option(None, "--tasks", help="Several tasks, comma-separated ids and/or MetaWorld sets (mt10, mt50, "
                              "ml10-train, …), each evaluated on the same seeds into one eval_info.json (default: a "
                              "multi-task checkpoint's own tasks)."),
    episodes: int = typer.Option(None, "--episodes", "-n", help=f"Episodes; episode i uses seed SEED+i (default: {_d('episodes')})."),
    seed: int = typer.Option(None, "--seed", help=f"First episode seed (default: {_d('seed')}, never a seed of collected data)."),
    baselines: bool = typer.Option(None, "--baselines/--no-baselines", help="Also run the prior policy and (MetaWorld) the "
                                   f"scripted expert on the same seeds, for comparison (default: {_d('baselines')})."),
    mode: str = typer.Option(None, "--mode", help="mppi (plan with the world model) | policy (the prior policy alone) (default: "
                            "the agent's own way, its `plan` setting: mppi, or policy for an agent fine-tuned with --act policy)."),
    videos: int = typer.Option(None, "--videos", help=f"Record mp4 videos of the first K episodes (default: {_d('videos')})."),
    camera: str = typer.Option(None, "--camera", help=f"Camera for the videos (default: {_d('camera')})."),
    video_size: int = typer.Option(None, "--video-size", help=f"Video frame size in pixels (default: {_d('video_size')})."),
    out: Path = typer.Option(None, "--out", "-o", help="Output folder (default runs/evaluate/<timestamp>_<suite>-<task>_<mode or policy>_<seed>)."),
    device: str = typer.Option(None, "--device", help=f"auto | cpu | cuda (default: {_d('device')})."),
    overwrite: bool = typer.Option(None, "--overwrite", help="Replace an existing --out."),
    env_set: list[str] = typer.Option(None, "--env", help="An environment protocol setting, over configs/env/ and the "
                                      "checkpoint's (a fine-tuned one's), e.g. --env max_env_steps=500."),
    plan_set: list[str] = typer.Option(None, "--plan", help="Plan with other MPPI settings than the checkpoint's, "
                                       "e.g. --plan mppi_trust_radius=0.2 (the offline recipe; docs/guide/finetune-evaluate.md)."),
    log_model: bool = typer.Option(None, "--log-model", help="Per episode, write videos/*.mcap: the real episode with the "
                                   "camera image beside what the model predicted (reward, value, codes, plan); Foxglove/Rerun "
                                   "open it, `dcwm datasets inspect` summarises it."),
    batch_envs: int = typer.Option(None, "--batch-envs", help="A checkpoint's episodes run this many at a time, one batched "
                                   "plan a step; it changes the speed, and the results only by float rounding "
                                   "(default: 10 on a GPU, 4 on the CPU)."),
    agent_set: list[str] = typer.Option(None, "--set", hidden=True, help="Not an option here: names the right one."),
) -> None:
    """Run seeded evaluation episodes; write eval_info.json, metrics.csv, videos/*.mp4 and plots/*.png.

    Example: dcwm evaluate --checkpoint runs/reach --task mw/reach-v3 --episodes 20 --videos 2 --out runs/reach-eval
    """
    from dcwm_pipeline.evaluation.evaluate import check_evaluate, evaluate, evaluation_tasks

    parse_channel("--set", agent_set, "evaluate")  # --set sets the agent on pretrain/finetune: one line naming the right flag
    cfg = EvaluateConfig(**given(task=task, tasks=split_list(tasks) if tasks is not None else None, checkpoint=str(checkpoint) if checkpoint else None, policy=policy, mode=mode,
                                 episodes=episodes, seed=seed, baselines=baselines, videos=videos, camera=camera,
                                 video_size=video_size, out=str(out) if out else None, device=device, overwrite=overwrite,
                                 env=parse_channel("--env", env_set, "evaluate"), planner=parse_channel("--plan", plan_set, "evaluate"),
                                 log_model=log_model, batch_envs=batch_envs))
    check_out_folder(out)
    note_output(out)
    check_evaluate(cfg)
    trained = None
    from dcwm_pipeline.peers import is_peer_run

    peer = cfg.checkpoint is not None and is_peer_run(cfg.checkpoint)  # a model-free peer's run: one task, its own
    if cfg.checkpoint is not None and not peer:
        from dcwm_pipeline.agent.checkpoint import read_checkpoint_info

        trained = read_checkpoint_info(cfg.checkpoint)
    total = cfg.episodes * (1 if peer else sum(len(ids) for _, ids in evaluation_tasks(cfg, trained)))
    progress = Progress(TextColumn("[bold]evaluate"), BarColumn(), MofNCompleteColumn(), TextColumn("{task.fields[info]}"),
                        TimeElapsedColumn(), console=console, disable=not console.is_terminal)
    wins = {"n": 0}
    with progress:
        bar = progress.add_task("evaluate", total=total, info="")

        def on_episode(i: int, row: dict) -> None:
            wins["n"] += row["success_any"]
            progress.update(bar, advance=1, info=f"success {wins['n'] / (i + 1):.0%}")

        info = evaluate(cfg, on_episode)
    a = info["aggregate"]
    for name, t in info.get("by_task", {}).items():  # several tasks: a line each, then their mean
        b = t["aggregate"]
        console.print(f"{name}: success_any {b['success_any']:.0%}, success_final {b['success_final']:.0%}, return "
                      f"{b['return_mean']:.1f}" + "".join(f"; {k} {v['success_any']:.0%} / {v['success_final']:.0%}"
                                                          for k, v in t["baselines"].items()), highlight=False)
    what = info["task"] if "task" in info else f"mean of {a['tasks']} tasks"
    console.print(
        f"{what} ({info['mode']}), {a['episodes']} episodes: success_any {a['success_any']:.0%} "
        f"(95% CI {a['success_any_ci95'][0]:.0%}–{a['success_any_ci95'][1]:.0%}), success_final {a['success_final']:.0%}, "
        f"return {a['return_mean']:.1f} ± {a['return_std']:.1f}\nresults: {info['out']}/eval_info.json, metrics.csv"
        + (f", videos/ ({cfg.videos})" if cfg.videos else "") + (f", videos/*.mcap ({cfg.episodes}, model log)" if cfg.log_model else "")
        + f"; plots: {', '.join(Path(p).name for p in info['plots'])}",
        highlight=False,
    )
    for name, b in info["baselines"].items():
        console.print(f"  same seeds, {name}{' (mean over tasks)' if 'by_task' in info else ''}: success_any {b['success_any']:.0%}, success_final {b['success_final']:.0%}, "
                      f"return {b['return_mean']:.1f}", highlight=False)
