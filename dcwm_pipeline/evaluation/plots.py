"""PNG plots: a run's learning curve, success per task, and the run beside the published DCWM / TD-MPC2 curves."""

from __future__ import annotations

import csv
from importlib import resources
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

from dcwm_pipeline.data.files import save_figure  # noqa: E402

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


def plot_learning_curve(metrics_csv: Path, out: Path) -> Path | None:
    """Success vs env steps for an online run; losses and held-out accuracy vs updates for a pretraining run."""
    rows = _read_metrics(metrics_csv)
    if not rows:
        return None
    fig, ax = plt.subplots(figsize=(6, 4))
    if "eval_success_any" in rows[0]:
        pts = [(float(r["env_step"]), float(r["eval_success_any"])) for r in rows if r.get("eval_success_any")]
        fin = [(float(r["env_step"]), float(r["eval_success_final"])) for r in rows if r.get("eval_success_final")]
        if pts:
            ax.plot(*zip(*pts), marker="o", label="success_any")
        if fin:
            ax.plot(*zip(*fin), marker="s", label="success_final")
        ax.set_xlabel("env steps")
        ax.set_ylabel("success rate")
        ax.set_ylim(-0.05, 1.05)
    else:
        for key, label in (("next_code_acc", "next-code accuracy (train)"), ("heldout_next_code_acc", "next-code accuracy (held out)")):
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


def plot_success_per_task(results: dict[str, dict[str, Any]], out: Path) -> Path:
    """Bars of success_any and success_final per task, with the bootstrap 95% interval on success_any."""
    tasks = list(results)
    fig, ax = plt.subplots(figsize=(max(4, 1.6 * len(tasks) + 2), 4))
    xs = range(len(tasks))
    s_any = [results[t]["success_any"] for t in tasks]
    s_fin = [results[t]["success_final"] for t in tasks]
    err = [[a - results[t]["success_any_ci95"][0] for a, t in zip(s_any, tasks)],
           [results[t]["success_any_ci95"][1] - a for a, t in zip(s_any, tasks)]]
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
    ax.errorbar([env_steps], [ours["success_any"]], yerr=[[ours["success_any"] - lo], [hi - ours["success_any"]]],
                fmt="*", markersize=14, color="black", capsize=4, label=label)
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
    """Column-wise mean over seeds of [(env_step, success_any, success_final, return), …], up to the shortest."""
    n = min(len(c) for c in curves)
    return [[sum(c[i][j] for c in curves) / len(curves) for j in range(len(curves[0][0]))] for i in range(n)]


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
        color = "tab:orange" if kind == "scratch" else "tab:gray" if kind.startswith("scratch") else next(colors, "black")
        for curve in curves:
            ax.plot([c[0] for c in curve], [c[1] for c in curve], color=color, alpha=0.3, linewidth=1)
        if curves:
            mean = mean_curve(curves)
            seeds = f"{len(curves)} seed{'s' * (len(curves) > 1)}"
            for col, style, metric in ((1, "-", "success_any"), (2, "--", "success_final")):
                ax.plot([m[0] for m in mean], [m[col] for m in mean], color=color, marker="o", linestyle=style,
                        linewidth=2.5, label=f"{kind} {metric} (mean, {seeds})")
    ax.set_xlabel("online env steps")
    ax.set_ylabel("eval success rate")
    ax.set_ylim(-0.05, 1.05)
    ax.set_title(f"{task}: fine-tuned vs from scratch")
    ax.legend(loc="upper center", bbox_to_anchor=(0.5, -0.15), fontsize=8)  # below the axes: recipe names are long
    save_figure(fig, out, bbox_inches="tight")
    plt.close(fig)
    return out
