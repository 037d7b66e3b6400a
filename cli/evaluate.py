"""`dcwm evaluate`: success rates, returns, videos and plots for a checkpoint or a reference policy."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

from dcwm_pipeline.settings import EvaluateConfig

from .common import check_out_folder, console, note_output
from .options import settings_command


# --set sets the agent on pretrain/finetune: one line naming the right flag
@settings_command(EvaluateConfig, "evaluate")
def evaluate_command(given: dict[str, Any]) -> None:
    """Run seeded evaluation episodes; write eval_info.json, metrics.csv, videos/*.mp4 and plots/*.png.

    Example: dcwm evaluate --checkpoint runs/reach --task mw/reach-v3 --episodes 20 --videos 2 --out runs/reach-eval
    """
    from dcwm_pipeline.evaluation.evaluate import check_evaluate, evaluate, evaluation_tasks

    cfg = EvaluateConfig(**given)
    check_out_folder(cfg.out)
    note_output(cfg.out)
    check_evaluate(cfg)
    trained = None
    from dcwm_pipeline.peers import is_peer_run

    peer = cfg.checkpoint is not None and is_peer_run(cfg.checkpoint)  # a model-free peer's run: one task, its own
    if cfg.checkpoint is not None and not peer:
        from dcwm_pipeline.agent.checkpoint import read_checkpoint_info

        trained = read_checkpoint_info(cfg.checkpoint)
    total = cfg.episodes * (1 if peer else sum(len(ids) for _, ids in evaluation_tasks(cfg, trained)))
    progress = Progress(
        TextColumn("[bold]evaluate"),
        BarColumn(),
        MofNCompleteColumn(),
        TextColumn("{task.fields[info]}"),
        TimeElapsedColumn(),
        console=console,
        disable=not console.is_terminal,
    )
    wins = {"n": 0}
    with progress:
        bar = progress.add_task("evaluate", total=total, info="")

        def on_episode(i: int, row: dict) -> None:
            wins["n"] += row["success_any"]
            progress.update(bar, advance=1, info=f"success {wins['n'] / (i + 1):.0%}")

        info = evaluate(cfg, on_episode, trained)
    a = info["aggregate"]
    for name, t in info.get("by_task", {}).items():  # several tasks: a line each, then their mean
        b = t["aggregate"]
        console.print(
            f"{name}: success_any {b['success_any']:.0%}, success_final {b['success_final']:.0%}, return "
            f"{b['return_mean']:.1f}"
            + "".join(f"; {k} {v['success_any']:.0%} / {v['success_final']:.0%}" for k, v in t["baselines"].items()),
            highlight=False,
        )
    what = info["task"] if "task" in info else f"mean of {a['tasks']} tasks"
    console.print(
        f"{what} ({info['mode']}), {a['episodes']} episodes: success_any {a['success_any']:.0%} (95% CI "
        f"{a['success_any_ci95'][0]:.0%}–{a['success_any_ci95'][1]:.0%}), success_final {a['success_final']:.0%}, "
        f"return {a['return_mean']:.1f} ± {a['return_std']:.1f}\nresults: {info['out']}/eval_info.json, metrics.csv"
        + (f", videos/ ({cfg.videos})" if cfg.videos else "")
        + (f", videos/*.mcap ({cfg.episodes}, model log)" if cfg.log_model else "")
        + f"; plots: {', '.join(Path(p).name for p in info['plots'])}",
        highlight=False,
    )
    for name, b in info["baselines"].items():
        console.print(
            f"  same seeds, {name}{' (mean over tasks)' if 'by_task' in info else ''}: success_any "
            f"{b['success_any']:.0%}, success_final {b['success_final']:.0%}, return {b['return_mean']:.1f}",
            highlight=False,
        )
