"""A sweep folder's finished jobs as one table: per task, the mean over tasks with a bootstrap 95 % CI and the IQM.

It reads only the `done` records (the jobs' summaries), so it runs at any time, on a sweep still going or killed:
what is finished is reported, what is not is counted as missing. Writes report/summary.csv, summary.json and
report.png (mean success against online env steps beside the published DCWM / TD-MPC2 curves of the same tasks).
"""

from __future__ import annotations

import csv
import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from dcwm_pipeline.errors import DcwmError
from dcwm_pipeline.evaluation.metrics import bootstrap_ci


def iqm(values: np.ndarray) -> float:
    """Interquartile mean (rliable's IQM): the mean of the middle 50 % of scores, a quarter cut from each end."""
    v = np.sort(np.asarray(values, dtype=np.float64).ravel())
    if len(v) == 0:
        return float("nan")
    cut = int(0.25 * len(v))
    return float(v[cut: len(v) - cut].mean())


@dataclass
class SeedResult:
    """One (task, seed): its final success, its fine-tuning evaluations, and the stages' wall clock."""

    task: str
    seed: int
    success_any: float | None = None
    success_final: float | None = None
    final_return: float | None = None
    source: str | None = None  # evaluate | finetune (its last evaluation)
    evaluations: list[dict[str, float]] = field(default_factory=list)  # finetune's: env_step, success_any, success_final, return
    seconds: dict[str, float] = field(default_factory=dict)  # stage → s
    online_env_steps: int = 0


@dataclass
class SweepReport:
    out: Path
    seeds: list[SeedResult]
    rows: list[dict[str, Any]]  # one per task
    mean: dict[str, Any]  # over tasks
    ci95: dict[str, tuple[float, float]]
    iqm: dict[str, float]
    eval_steps: list[int]
    missing: list[str]  # jobs of sweep.yaml without `done`
    files: list[Path] = field(default_factory=list)


def _records(out: Path) -> list[dict[str, Any]]:
    recs = []
    for path in sorted(out.glob("*/*/*/*/done")):  # <out>/<suite>/<task>/<seed>/<stage>/done
        try:
            recs.append(json.loads(path.read_text()))
        except (OSError, json.JSONDecodeError):
            continue
    return recs


def _expected(out: Path) -> list[str]:
    path = out / "sweep.yaml"
    if not path.exists():
        return []
    import yaml

    spec = yaml.safe_load(path.read_text()) or {}
    return [f"{t}/{s}/{st}" for s in spec.get("seeds", []) for t in spec.get("tasks", []) for st in spec.get("stages", [])]


def seed_results(records: list[dict[str, Any]]) -> list[SeedResult]:
    by: dict[tuple[str, int], SeedResult] = {}
    for r in records:
        sr = by.setdefault((r["task"], r["seed"]), SeedResult(r["task"], r["seed"]))
        sr.seconds[r["stage"]] = float(r["seconds"])
        res = r["result"]
        if r["stage"] == "finetune":
            sr.evaluations = res["evaluations"]
            sr.online_env_steps = max(sr.online_env_steps, int(res["env_steps"]))
            if sr.source != "evaluate" and sr.evaluations:
                last = sr.evaluations[-1]
                sr.success_any, sr.success_final, sr.final_return = last["success_any"], last["success_final"], last["return"]
                sr.source = "finetune"
        elif r["stage"] == "evaluate":
            a = res["aggregate"]
            sr.success_any, sr.success_final, sr.final_return = a["success_any"], a["success_final"], a["return_mean"]
            sr.source = "evaluate"
            sr.online_env_steps = max(sr.online_env_steps, int(res.get("online_env_steps", 0)))
    return sorted(by.values(), key=lambda s: (s.task, s.seed))


def build_report(out: Path) -> SweepReport:
    """The report of every finished job in `out` (nothing is written)."""
    out = Path(out)
    if not out.is_dir():
        raise DcwmError(f"sweep folder not found: {out}")
    records = _records(out)
    if not records:
        raise DcwmError(f"{out} holds no finished sweep job (no <task>/<seed>/<stage>/done)")
    done = {f"{r['task']}/{r['seed']}/{r['stage']}" for r in records}
    seeds = seed_results(records)
    steps = sorted({e["env_step"] for s in seeds for e in s.evaluations})
    tasks = sorted({s.task for s in seeds})
    rows = []
    for task in tasks:
        rs = [s for s in seeds if s.task == task]
        scored = [s for s in rs if s.success_any is not None]
        row: dict[str, Any] = {"task": task, "seeds": len(rs), "scored_seeds": len(scored)}
        for key in ("success_any", "success_final", "final_return"):
            row[key] = float(np.mean([getattr(s, key) for s in scored])) if scored else float("nan")
        for step in steps:
            vals = [e["return"] for s in rs for e in s.evaluations if e["env_step"] == step]
            row[f"return@{step}"] = float(np.mean(vals)) if vals else float("nan")
            vals = [e["success_any"] for s in rs for e in s.evaluations if e["env_step"] == step]
            row[f"success_any@{step}"] = float(np.mean(vals)) if vals else float("nan")
        row["minutes"] = float(np.mean([sum(s.seconds.values()) for s in rs])) / 60
        rows.append(row)
    keys = [k for k in rows[0] if k not in ("task", "seeds", "scored_seeds")]
    mean: dict[str, Any] = {"task": "mean", "seeds": sum(r["seeds"] for r in rows), "scored_seeds": sum(r["scored_seeds"] for r in rows)}
    ci: dict[str, tuple[float, float]] = {}
    for k in keys:
        vals = np.array([r[k] for r in rows], dtype=float)
        vals = vals[np.isfinite(vals)]
        mean[k] = float(vals.mean()) if len(vals) else float("nan")
        ci[k] = bootstrap_ci(vals) if len(vals) else (float("nan"), float("nan"))
    iqms = {k: iqm(np.array([getattr(s, k) for s in seeds if s.success_any is not None]))
            for k in ("success_any", "success_final")}  # over every (task, seed) run, as rliable pools them
    missing = [k for k in _expected(out) if k not in done]
    return SweepReport(out, seeds, rows, mean, ci, iqms, steps, missing)


def write_report(report: SweepReport) -> SweepReport:
    """summary.csv (a row per task and the mean), summary.json (also every seed, the CIs and IQMs), report.png."""
    folder = report.out / "report"
    folder.mkdir(exist_ok=True)
    with open(folder / "summary.csv", "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=list(report.rows[0]))
        w.writeheader()
        w.writerows([*report.rows, report.mean])
    (folder / "summary.json").write_text(json.dumps(
        {"rows": report.rows, "mean": report.mean, "ci95": report.ci95, "iqm": report.iqm, "missing": report.missing,
         "seeds": [vars(s) for s in report.seeds]}, indent=1, default=float))
    report.files = [folder / "summary.csv", folder / "summary.json"]
    png = plot_report(report, folder / "report.png")
    if png is not None:
        report.files.append(png)
    return report


def plot_report(report: SweepReport, path: Path) -> Path | None:
    """Mean success over tasks against online env steps (fine-tuning's evaluations, then the final evaluation),
    beside the published from-scratch DCWM / TD-MPC2 mean over the same MetaWorld tasks."""
    from dcwm_pipeline.evaluation.plots import plt, reference_curves

    scored = [s for s in report.seeds if s.success_any is not None]
    if not scored:
        return None
    fig, ax = plt.subplots(figsize=(6.5, 4))
    tasks = sorted({s.task for s in scored})
    for metric, style in (("success_any", "-o"), ("success_final", "--s")):
        xs, ys = [], []
        for step in report.eval_steps:
            per_task = [np.mean([e[metric] for s in scored if s.task == t for e in s.evaluations if e["env_step"] == step])
                        for t in tasks if any(e["env_step"] == step for s in scored if s.task == t for e in s.evaluations)]
            if per_task:
                xs.append(step)
                ys.append(100 * float(np.mean(per_task)))
        if xs:
            ax.plot(xs, ys, style, label=f"dcwm sweep, fine-tuning evaluations ({metric})")
    final_x = max(1, int(np.mean([s.online_env_steps for s in scored])))
    key = "success_any"
    lo, hi = report.ci95[key]
    m = report.mean[key]
    ax.errorbar([final_x], [100 * m], yerr=[[100 * (m - lo)], [100 * (hi - m)]], fmt="*", markersize=14, color="black",
                capsize=4, label=f"dcwm sweep, final {key} (mean of {len(tasks)} tasks, 95 % CI)")
    mw = [t.split("/", 1)[1] for t in tasks if t.startswith("mw/")]
    for method, color in (("DCWM", "tab:green"), ("TD-MPC2", "tab:red")):
        curves = [dict(reference_curves(t).get(method, [])) for t in mw]
        curves = [c for c in curves if c]
        if not curves:
            continue
        common = sorted(set.intersection(*(set(c) for c in curves)))
        if common:
            ax.plot(common, [100 * float(np.mean([c[x] for c in curves])) for x in common], ":", color=color,
                    label=f"published {method}, online from scratch ({len(curves)} of these tasks)")
    ax.set_xscale("symlog", linthresh=1e4)
    ax.set_xlabel("online env steps")
    ax.set_ylabel(f"mean success over {len(tasks)} tasks (%)")
    ax.set_ylim(-2, 102)
    ax.legend(fontsize=7, loc="upper center", bbox_to_anchor=(0.5, -0.16), ncol=1)
    fig.savefig(path, dpi=110, bbox_inches="tight")
    plt.close(fig)
    return path
