"""PNG plots: a run's learning curve and training curves, success per task, and the run beside the published DCWM /
TD-MPC2 curves."""

from __future__ import annotations

import csv
from importlib import resources
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

from dcwm_pipeline.data.files import save_figure  # noqa: E402
from dcwm_pipeline.evaluation.metrics import wilson_ci  # noqa: E402

REFERENCE_TABLE = "reference_mw_success.csv"


def reference_curves(task: str) -> dict[str, list[tuple[int, float]]]:
    """Published mean success vs env steps for a MetaWorld task: {'DCWM': [(step, success)], 'TD-MPC2': …}."""
    curves: dict[str, list[tuple[int, float]]] = {}
    text = resources.files("dcwm_pipeline.evaluation").joinpath(REFERENCE_TABLE).read_text()
    for row in csv.DictReader(text.splitlines()):
        if row["task"] == task:
            curves.setdefault(row["method"], []).append((int(row["env_step"]), float(row["success"])))
    return curves


def _read_metrics(path: Path) -> list[dict[str, str]]:
    with open(path, newline="") as fh:
        return list(csv.DictReader(fh))


def _config_eval_episodes(run_dir: Path) -> int | None:
    """finetune's eval_episodes from the run's config.yaml: the episode count of rows logged before the column was."""
    try:
        import yaml

        return int(
            (yaml.safe_load((run_dir / "config.yaml").read_text()) or {}).get("finetune", {}).get("eval_episodes")
        )
    except (OSError, TypeError, ValueError, AttributeError):
        return None


def evaluation_points(metrics_csv: Path, metric: str) -> list[tuple[float, float, tuple[float, float] | None]]:
    """An online run's evaluations of `metric` (eval_<metric>): (env step, mean, its Wilson 95 % interval or None).

    metrics.csv keeps each evaluation's mean and episode count; success is 0 or 1 per episode, so the two give the
    interval (the episode count of older runs from their config.yaml)."""
    rows = _read_metrics(metrics_csv)
    fallback = _config_eval_episodes(metrics_csv.parent)
    points = []
    for r in rows:
        if not r.get(f"eval_{metric}"):
            continue
        mean, n = float(r[f"eval_{metric}"]), int(float(r["eval_episodes"])) if r.get("eval_episodes") else fallback
        points.append((float(r["env_step"]), mean, wilson_ci(round(mean * n), n) if n else None))
    return points


def plot_learning_curve(
    metrics_csv: Path,
    out: Path,
    task: str | None = None,
    baselines: dict[str, Any] | None = None,
    evaluation: tuple[int, dict[str, Any]] | None = None,
) -> Path | None:
    """An online run: success_any and success_final against online env steps from 0 (the pretrained agent's
    evaluation, when finetune made one), each in-loop evaluation with its Wilson 95 % band; `baselines` (an
    evaluation's, on its seeds: the prior policy, the scripted expert) as levels, and `evaluation` (env steps, its
    aggregate) as a point of its own. A pretraining run: next-code accuracy and cross-entropy against updates."""
    rows = _read_metrics(metrics_csv)
    if not rows:
        return None
    if "eval_success_any" not in rows[0]:
        return _plot_pretrain_curve(rows, metrics_csv, out)
    counts = {int(float(r["eval_episodes"])) for r in rows if r.get("eval_episodes")}
    each = f", {counts.pop()} episodes each" if len(counts) == 1 else ""
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.2), sharey=True)
    for ax, metric in zip(axes, ("success_any", "success_final")):
        pts = evaluation_points(metrics_csv, metric)
        if pts:
            xs, ys = [p[0] for p in pts], [100 * p[1] for p in pts]
            ax.plot(xs, ys, "-o", color="tab:blue", markersize=5, label=f"evaluations during fine-tuning{each}")
            banded = [p for p in pts if p[2] is not None]
            if banded:
                ax.fill_between(
                    [p[0] for p in banded],
                    [100 * p[2][0] for p in banded],
                    [100 * p[2][1] for p in banded],
                    color="tab:blue",
                    alpha=0.15,
                    linewidth=0,
                    label="95 % CI (Wilson)",
                )
        if evaluation is not None:
            steps, agg = evaluation
            n = int(agg.get("episodes", 0))
            y = 100 * agg[metric]
            lo, hi = wilson_ci(round(agg[metric] * n), n)
            ax.errorbar(
                [steps],
                [y],
                yerr=[[y - 100 * lo], [100 * hi - y]],
                fmt="*",
                markersize=13,
                color="black",
                capsize=4,
                label=f"this evaluation ({n} episodes)",
            )
        for (name, b), (color, style) in zip((baselines or {}).items(), (("tab:orange", "-."), ("tab:green", "--"))):
            level_line(
                ax,
                100 * b[metric],
                color,
                style,
                f"{name} (this evaluation's seeds, {b.get('episodes', '?')} episodes)",
            )
        ax.set_xlim(left=0)
        ax.set_ylim(-3, 108)
        ax.set_xlabel("online env steps")
        ax.set_title(metric)
        ax.grid(alpha=0.3)
    axes[0].set_ylabel("success rate (%)")
    handles, labels = axes[0].get_legend_handles_labels()
    # below: the bands stay clear
    fig.legend(handles, labels, fontsize=8, loc="upper center", bbox_to_anchor=(0.5, 0.0), ncol=3)
    fig.suptitle(f"{task or metrics_csv.parent.name}: success during fine-tuning (0 = the pretrained agent)")
    fig.tight_layout()
    save_figure(fig, out, bbox_inches="tight")
    plt.close(fig)
    return out


def level_line(ax: Any, y: float, color: str, style: str, label: str) -> None:
    """A reference level across the axes, its value written at its right end (the legend is shared by panels whose
    levels differ)."""
    ax.axhline(y, color=color, linestyle=style, linewidth=1.5, label=label)
    ax.annotate(
        f"{y:.0f} %",
        xy=(1, y),
        xycoords=("axes fraction", "data"),
        xytext=(-3, 2),
        textcoords="offset points",
        ha="right",
        va="bottom",
        fontsize=8,
        color=color,
    )


def _plot_pretrain_curve(rows: list[dict[str, str]], metrics_csv: Path, out: Path) -> Path:
    fig, ax = plt.subplots(figsize=(6, 4))
    for key, label in (
        ("next_code_acc", "next-code accuracy (train)"),
        ("heldout_next_code_acc", "next-code accuracy (held out)"),
    ):
        pts = [(float(r["step"]), float(r[key])) for r in rows if r.get(key)]
        if pts:
            ax.plot(*zip(*pts), label=label)
    ax.set_xlabel("updates")
    ax.set_ylabel("accuracy")
    ax2 = ax.twinx()
    pts = [(float(r["step"]), float(r["consistency_loss"])) for r in rows if r.get("consistency_loss")]
    if pts:
        ax2.plot(*zip(*pts), color="gray", linestyle="--", label="CE loss")
        ax2.set_ylabel("cross-entropy")
    ax.legend(loc="best")
    ax.set_title(f"learning curve: {metrics_csv.parent.name}")
    fig.tight_layout()
    save_figure(fig, out)
    plt.close(fig)
    return out


TRAINING_PANELS = (
    ("world-model loss", (("wm_loss", "total"), ("consistency_loss", "code consistency (CE)"))),
    ("reward error", (("reward_loss", "reward MSE (train)"), ("heldout_reward_mae", "reward MAE (held out)"))),
    ("Q", (("q_mean", "mean Q"), ("q_target", "TD target"))),
    ("actor loss", (("actor_loss", "actor (TD3 + BC)"), ("bc_loss", "BC term"))),
)


def plot_training_curves(metrics_csv: Path, out: Path, task: str | None = None) -> Path | None:
    """The losses a run logged against its steps (env steps online, updates offline): world-model loss, reward error,
    Q and actor loss, one panel each; None when it logged none of them."""
    rows = _read_metrics(metrics_csv)
    if not rows or not any(key in rows[0] for _, keys in TRAINING_PANELS for key, _ in keys):
        return None
    x_key, x_label = ("env_step", "online env steps") if "env_step" in rows[0] else ("step", "updates")
    fig, axes = plt.subplots(2, 2, figsize=(10, 6.5), sharex=True)
    for ax, (title, keys) in zip(axes.ravel(), TRAINING_PANELS):
        for key, label in keys:
            pts = [(float(r[x_key]), float(r[key])) for r in rows if r.get(key)]
            if pts:
                ax.plot(*zip(*pts), marker="." if len(pts) < 50 else None, label=label)
        ax.set_title(title)
        ax.grid(alpha=0.3)
        if ax.lines:
            ax.legend(loc="best", fontsize=8)
    for ax in axes[1]:
        ax.set_xlabel(x_label)
    fig.suptitle(f"{task or metrics_csv.parent.name}: training ({metrics_csv.parent.name}/metrics.csv)")
    fig.tight_layout()
    save_figure(fig, out)
    plt.close(fig)
    return out


def plot_success_per_task(results: dict[str, dict[str, Any]], out: Path) -> Path:
    """Bars of success_any and success_final per task, with the bootstrap 95% interval on success_any."""
    tasks = list(results)
    fig, ax = plt.subplots(figsize=(max(4, 1.6 * len(tasks) + 2), 4))
    xs = range(len(tasks))
    s_any = [results[t]["success_any"] for t in tasks]
    s_fin = [results[t]["success_final"] for t in tasks]
    err = [
        [a - results[t]["success_any_ci95"][0] for a, t in zip(s_any, tasks)],
        [results[t]["success_any_ci95"][1] - a for a, t in zip(s_any, tasks)],
    ]
    ax.bar([x - 0.2 for x in xs], s_any, 0.4, yerr=err, capsize=4, label="success_any")
    ax.bar([x + 0.2 for x in xs], s_fin, 0.4, label="success_final")
    ax.set_xticks(list(xs), tasks)
    ax.set_ylim(0, 1.05)
    ax.set_ylabel("success rate")
    ax.legend(loc="best")
    fig.tight_layout()
    save_figure(fig, out)
    plt.close(fig)
    return out


def plot_reference_comparison(task: str, ours: dict[str, Any], env_steps: int, label: str, out: Path) -> Path | None:
    """Our success_any at `env_steps` online steps over the published DCWM and TD-MPC2 curves for the task."""
    curves = reference_curves(task)
    if not curves:
        return None
    fig, ax = plt.subplots(figsize=(6, 4))
    for method, pts in curves.items():
        ax.plot(*zip(*sorted(pts)), marker=".", label=f"{method} (published, online from scratch)")
    lo, hi = ours["success_any_ci95"]
    ax.errorbar(
        [env_steps],
        [ours["success_any"]],
        yerr=[[ours["success_any"] - lo], [hi - ours["success_any"]]],
        fmt="*",
        markersize=14,
        color="black",
        capsize=4,
        label=label,
    )
    ax.set_xscale("symlog", linthresh=1e4)
    ax.set_xlabel("online env steps")
    ax.set_ylabel("success rate")
    ax.set_ylim(-0.05, 1.05)
    ax.set_title(task)
    ax.legend(loc="best", fontsize=8)
    fig.tight_layout()
    save_figure(fig, out)
    plt.close(fig)
    return out


def runs_by_kind(results: dict[str, dict[str, Any]]) -> dict[str, list[dict[str, Any]]]:
    """Group finetune-vs-scratch runs ("<kind>_seed<N>" → {"curve": …}) with a curve into {kind: [run per seed]}."""
    kinds: dict[str, list[dict[str, Any]]] = {}
    for name, run in results.items():
        if run["curve"]:
            kinds.setdefault(name.rsplit("_seed", 1)[0], []).append(run)
    return kinds


def mean_curve(curves: list[list]) -> list[list[float]]:
    """Column-wise mean over seeds of [(env_step, success_any, success_final, return), …] at the env steps every seed
    evaluated at (a run with its step-0 evaluation pools with one without it)."""
    by_step = [{c[0]: c for c in curve} for curve in curves]
    steps = sorted(set.intersection(*(set(b) for b in by_step)))
    return [[sum(b[s][j] for b in by_step) / len(by_step) for j in range(len(curves[0][0]))] for s in steps]


def plot_finetune_vs_scratch(task: str, results: dict[str, dict[str, Any]], out: Path) -> Path:
    """Eval success vs online env steps per kind (finetuned, scratch, and recipes of either such as
    "finetuned [mppi_trust_radius=0.2]"): thin success_any per seed, thick means of success_any (solid) and
    success_final (dashed).

    `results` maps "<kind>_seed<N>" to {"curve": [(env_step, success_any, success_final, return), …]}, as
    benchmarks/finetune_vs_scratch.py writes it.
    """
    fig, ax = plt.subplots(figsize=(6, 4))
    kinds = runs_by_kind(results)
    colors = iter(["tab:blue", "tab:green", "tab:purple", "tab:red", "tab:brown"])
    for kind in sorted(kinds):
        curves = [run["curve"] for run in kinds[kind]]
        color = (
            "tab:orange" if kind == "scratch" else "tab:gray" if kind.startswith("scratch") else next(colors, "black")
        )
        for curve in curves:
            ax.plot([c[0] for c in curve], [c[1] for c in curve], color=color, alpha=0.3, linewidth=1)
        if curves:
            mean = mean_curve(curves)
            seeds = f"{len(curves)} seed{'s' * (len(curves) > 1)}"
            for col, style, metric in ((1, "-", "success_any"), (2, "--", "success_final")):
                ax.plot(
                    [m[0] for m in mean],
                    [m[col] for m in mean],
                    color=color,
                    marker="o",
                    linestyle=style,
                    linewidth=2.5,
                    label=f"{kind} {metric} (mean, {seeds})",
                )
    ax.set_xlabel("online env steps")
    ax.set_ylabel("eval success rate")
    ax.set_ylim(-0.05, 1.05)
    ax.set_title(f"{task}: fine-tuned vs from scratch")
    ax.legend(loc="upper center", bbox_to_anchor=(0.5, -0.15), fontsize=8)  # below the axes: recipe names are long
    save_figure(fig, out, bbox_inches="tight")
    plt.close(fig)
    return out
