"""A sweep folder's finished jobs as one table: per task, the mean over tasks with a bootstrap 95 % CI and the IQM.

It reads only the `done` records (the jobs' summaries), so it runs at any time, on a sweep still going or killed:
what is finished is reported, what is not is counted as missing. Writes report/summary.csv, summary.json and
report.png (mean success against online env steps beside the published DCWM / TD-MPC2 curves of the same tasks),
tasks.png (each task's success per arm, furthest below the scripted expert first).

With arms (spec.Arm), every arm is a column set of its own: success_any / success_final / return per task, the mean
over tasks with its bootstrap 95 % CI, rliable's IQM over runs and its probability that the default arm improves on
each other arm; the prior-policy baseline of the offline arm's evaluation is the behaviour-cloning arm (`bc`), the
scripted expert's the `expert` arm. report/arms.csv holds them.

Against other sweep folders (`dcwm sweep report A --against B`: the same tasks and seeds another way, e.g. MT10's
multi-task grid against its single-task one), B's arms join A's table as `<arm>@<B's folder name>`, with
P(A's default > each) and the core-minutes of the jobs behind each arm, written to A/report/against-B/.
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
from dcwm_pipeline.sweep.spec import DEFAULT_ARM, MULTITASK, SweepSpec, parse_arms, plan

BC_ARM, EXPERT_ARM = "bc", "expert"  # the arms also read from an evaluation's baselines (see seed_results)
# columns; other arms after these
ARM_ORDER = (
    BC_ARM,
    "offline",
    "prior-only",
    DEFAULT_ARM,
    "default-policy",
    "scratch",
    EXPERT_ARM,
)
METRICS = ("success_any", "success_final", "final_return")
# In report.png: the references drawn as levels (line styles), and the names arms are shown by.
LEVEL_ARMS = {BC_ARM: "-.", EXPERT_ARM: "--"}
FOLDER_SEP = "@"  # an arm of another sweep folder in a comparison: <arm>@<folder name>
DATA_JOBS = ("collect", "pretrain")  # the jobs every arm of a folder starts from, counted in `minutes` as DATA_KEY
DATA_KEY = "+".join(DATA_JOBS)
ARM_LABELS = {
    BC_ARM: "prior policy, offline",
    EXPERT_ARM: "scripted expert",
    "offline": "offline: pretrained agent, MPPI",
    DEFAULT_ARM: "fine-tuned",
    "default-policy": "fine-tuned, acting with its prior policy",
    "rlpd": "RLPD (SAC, SB3), dcwm's update ratio",
    "rlpd-utd20": "RLPD (SAC, SB3), its published update ratio 20",
    "iql": "IQL (d3rlpy), offline then online",
    "calql": "Cal-QL (d3rlpy), offline then online",
}


def iqm(values: np.ndarray) -> float:
    """Interquartile mean (rliable's IQM): the mean of the middle 50 % of scores, a quarter cut from each end."""
    v = np.sort(np.asarray(values, dtype=np.float64).ravel())
    if len(v) == 0:
        return float("nan")
    cut = int(0.25 * len(v))
    return float(v[cut : len(v) - cut].mean())


@dataclass
class SeedResult:
    """One (task, seed): its final success, its fine-tuning evaluations, and the stages' wall clock."""

    task: str
    seed: int
    arm: str = DEFAULT_ARM
    success_any: float | None = None
    success_final: float | None = None
    final_return: float | None = None
    source: str | None = None  # evaluate | finetune (its last evaluation)
    # finetune's: env_step, success_any, success_final, return
    evaluations: list[dict[str, float]] = field(default_factory=list)
    seconds: dict[str, float] = field(default_factory=dict)  # stage → core-seconds (job_seconds)
    online_env_steps: int = 0
    start: str | None = (
        None  # a fine-tuned arm: the arm that evaluated its starting agent (offline, or bc acting with it)
    )


@dataclass
class ArmTable:
    """Every arm side by side: per task, the mean over tasks with its 95 % CI, IQM, and P(default arm > arm)."""

    names: list[str]
    rows: list[dict[str, Any]]  # per task: "<arm>.<metric>" → mean over seeds
    mean: dict[str, float]  # "<arm>.<metric>" → mean over tasks
    ci95: dict[str, tuple[float, float]]
    iqm: dict[str, float]  # "<arm>.<metric>": rliable's IQM over every (task, seed) run
    # "<arm>.<metric>": rliable's probability that the default arm improves on it (common tasks)
    improvement: dict[str, float]
    minutes: dict[str, float] = field(default_factory=dict)  # job core-minutes over the tasks (see job_minutes)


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
    arm: str = DEFAULT_ARM  # the arm of `rows`
    arms: ArmTable | None = None  # with more than one arm
    files: list[Path] = field(default_factory=list)
    against: list[str] = field(default_factory=list)  # the names of the other sweep folders whose arms are in `arms`

    @property
    def folder(self) -> Path:
        """Where the report is written: <out>/report, or <out>/report/against-<names> in a comparison."""
        return self.out / "report" / ("against-" + "+".join(self.against)) if self.against else self.out / "report"


def _records(out: Path) -> list[dict[str, Any]]:
    recs = []
    for path in sorted(out.glob("*/*/*/*/done")):  # <out>/<suite>/<task>/<seed>/<stage>/done
        try:
            recs.append(json.loads(path.read_text()))
        except (OSError, json.JSONDecodeError):
            continue
    return recs


def _expected(out: Path) -> list[str]:
    """The job keys of the grid in <out>/sweep.yaml (written by the sweep, so already checked)."""
    path = out / "sweep.yaml"
    if not path.exists():
        return []
    import yaml

    raw = yaml.safe_load(path.read_text()) or {}
    spec = SweepSpec(
        tasks=tuple(raw.get("tasks", [])),
        seeds=tuple(raw.get("seeds", [])),
        stages=tuple(raw.get("stages", [])),
        pretrain=dict(raw.get("pretrain") or {}),
        arms=parse_arms(raw.get("arms")),
        checkpoint=raw.get("checkpoint"),
    )
    return [job.key for job, _ in plan(spec, None)]


def seed_results(records: list[dict[str, Any]]) -> list[SeedResult]:
    """One result per (task, seed, arm): the arm's evaluate stage, else its fine-tuning's last evaluation.

    An evaluation of the pretrained agent (0 online steps) with baselines also gives the behaviour-cloning arm (its
    prior policy, `bc`) where the `bc` arm did not run; any evaluation's scripted-expert baseline gives the `expert`
    arm (the same seeds)."""
    by: dict[tuple[str, int, str], SeedResult] = {}

    def result(task: str, seed: int, arm: str) -> SeedResult:
        return by.setdefault((task, seed, arm), SeedResult(task, seed, arm))

    for r in records:
        if r["task"].endswith(f"/{MULTITASK}"):  # a multi-task sweep's shared pretrain: each task's minutes get a share
            tasks = r["result"].get("tasks") or []
            for task in tasks:
                result(task, r["seed"], DEFAULT_ARM).seconds["pretrain"] = job_seconds(r) / len(tasks)
            continue
        sr = result(r["task"], r["seed"], r.get("arm", DEFAULT_ARM))
        sr.seconds[r["stage"]] = job_seconds(r)
        res = r["result"]
        if r["stage"] == "finetune":
            sr.evaluations = res["evaluations"]
            if not res.get(
                "from_scratch", not r.get("upstream")
            ):  # a trained start: the sweep's pretrain or checkpoint,
                # evaluated by the offline arm (MPPI) or as its baseline bc (the prior policy)
                sr.start = BC_ARM if res.get("act", r["options"].get("act")) == "policy" else "offline"
            sr.online_env_steps = max(sr.online_env_steps, int(res["env_steps"]))
            if sr.source != "evaluate" and sr.evaluations:
                last = sr.evaluations[-1]
                sr.success_any, sr.success_final, sr.final_return = (
                    last["success_any"],
                    last["success_final"],
                    last["return"],
                )
                sr.source = "finetune"
        elif r["stage"] == "evaluate":
            a = res["aggregate"]
            sr.success_any, sr.success_final, sr.final_return = a["success_any"], a["success_final"], a["return_mean"]
            sr.source = "evaluate"
            sr.online_env_steps = max(sr.online_env_steps, int(res.get("online_env_steps", 0)))
            for name, arm in (("prior policy", BC_ARM), ("scripted expert", EXPERT_ARM)):
                b = res.get("baselines", {}).get(name)
                if b is None or (arm == BC_ARM and sr.online_env_steps):
                    continue
                base = result(r["task"], r["seed"], arm)
                if base.source is None:
                    base.success_any, base.success_final, base.final_return = (
                        b["success_any"],
                        b["success_final"],
                        b["return_mean"],
                    )
                    base.source = "evaluate"
    order = {a: i for i, a in enumerate(ARM_ORDER)}
    return sorted(by.values(), key=lambda s: (s.task, s.seed, order.get(s.arm, len(order)), s.arm))


def _main_arm(seeds: list[SeedResult]) -> str:
    """The arm of the per-task table: the default one, else the first that ran and was scored (a sweep of peer arms
    alone: its collect jobs count as the default arm's, unscored)."""
    arms = [
        s.arm
        for s in seeds
        if s.arm not in (BC_ARM, EXPERT_ARM) and (s.arm == DEFAULT_ARM or s.success_any is not None)
    ]
    if DEFAULT_ARM in arms and not any(s.arm == DEFAULT_ARM and s.success_any is not None for s in seeds):
        arms = [a for a in arms if a != DEFAULT_ARM] or arms
    return DEFAULT_ARM if DEFAULT_ARM in arms or not arms else arms[0]


def _finished(out: Path) -> list[dict[str, Any]]:
    if not out.is_dir():
        raise DcwmError(f"sweep folder not found: {out}")
    records = _records(out)
    if not records:
        raise DcwmError(f"{out} holds no finished sweep job (no <task>/<seed>/<stage>/done)")
    return records


def other_folder_results(out: Path, against: list[Path]) -> tuple[list[str], list[SeedResult]]:
    """The other sweep folders' names and results, each arm renamed `<arm>@<folder name>` (names must differ from
    `out`'s)."""
    names = [out.resolve().name] + [Path(o).resolve().name for o in against]
    if len(set(names)) < len(names):
        raise DcwmError(
            f"sweep folders to compare need different names (their arms are told apart by them): {', '.join(names)}"
        )
    results = []
    for other, name in zip(against, names[1:]):
        for s in seed_results(_finished(Path(other))):
            s.arm, s.start = f"{s.arm}{FOLDER_SEP}{name}", s.start and f"{s.start}{FOLDER_SEP}{name}"
            results.append(s)
    return names[1:], results


def build_report(out: Path, against: list[Path] | tuple[Path, ...] = ()) -> SweepReport:
    """The report of every finished job in `out` (nothing is written); with `against`, those folders' arms beside
    its own in the arms table."""
    out = Path(out)
    records = _finished(out)
    done = {f"{r['task']}/{r['seed']}/{Path(r['dir']).name}" for r in records}
    every = seed_results(records)
    against_names, others = other_folder_results(out, list(against))
    main = _main_arm(every)
    seeds = [s for s in every if s.arm == main]
    steps = sorted({e["env_step"] for s in seeds for e in s.evaluations})
    tasks = sorted({s.task for s in every})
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
        runs = {s.seed for s in every if s.task == task}  # every arm's jobs of the task, per seed
        row["minutes"] = sum(sum(s.seconds.values()) for s in every if s.task == task) / max(len(runs), 1) / 60
        rows.append(row)
    keys = [k for k in rows[0] if k not in ("task", "seeds", "scored_seeds")]
    mean: dict[str, Any] = {
        "task": "mean",
        "seeds": sum(r["seeds"] for r in rows),
        "scored_seeds": sum(r["scored_seeds"] for r in rows),
    }
    ci: dict[str, tuple[float, float]] = {}
    for k in keys:
        vals = np.array([r[k] for r in rows], dtype=float)
        vals = vals[np.isfinite(vals)]
        mean[k] = float(vals.mean()) if len(vals) else float("nan")
        ci[k] = bootstrap_ci(vals) if len(vals) else (float("nan"), float("nan"))
    # over every (task, seed) run, as rliable pools them
    iqms = {
        k: iqm(np.array([getattr(s, k) for s in seeds if s.success_any is not None]))
        for k in ("success_any", "success_final")
    }
    missing = [k for k in _expected(out) if k not in done]
    compared = every + others
    arms = arm_table(compared, sorted({s.task for s in compared})) if len({s.arm for s in compared}) > 1 else None
    return SweepReport(out, compared, rows, mean, ci, iqms, steps, missing, main, arms, against=against_names)


def _arm_order(arm: str) -> tuple[int, str, str]:
    """Columns: the built-in arms in ARM_ORDER, each followed by the same arm of the other folders."""
    base, _, folder = arm.partition(FOLDER_SEP)
    return ARM_ORDER.index(base) if base in ARM_ORDER else len(ARM_ORDER), base, folder


def job_seconds(record: dict[str, Any]) -> float:
    """A job's cost: its process's CPU time (`core_seconds`), so a busy machine does not inflate it; records from
    before it was kept give their wall clock, the same at one core per job on an idle machine."""
    return float(record.get("core_seconds", record["seconds"]))


def job_minutes(seeds: list[SeedResult]) -> dict[str, float]:
    """Core-minutes of the jobs behind each arm, summed over tasks (each task's mean over its seeds): an arm's own
    finetune and evaluate jobs under its name, the collect and pretrain jobs all of a folder's arms start from under
    `collect+pretrain` (`collect+pretrain@<folder>`; a multi-task pretrain shared out over its tasks), each job's
    time its `job_seconds`."""
    per: dict[tuple[str, str], dict[int, float]] = {}
    for s in seeds:
        _, _, folder = s.arm.partition(FOLDER_SEP)
        for stage, sec in s.seconds.items():
            key = DATA_KEY + (FOLDER_SEP + folder if folder else "") if stage in DATA_JOBS else s.arm
            by_seed = per.setdefault((key, s.task), {})
            by_seed[s.seed] = by_seed.get(s.seed, 0.0) + sec / 60
    totals: dict[str, float] = {}
    for (key, _), by_seed in per.items():
        totals[key] = totals.get(key, 0.0) + float(np.mean(list(by_seed.values())))
    return dict(sorted(totals.items(), key=lambda kv: (not kv[0].startswith(DATA_KEY), _arm_order(kv[0]))))


def arm_table(seeds: list[SeedResult], tasks: list[str]) -> ArmTable:
    """Each arm's success and return per task and over tasks; IQM and probability of improvement from rliable."""
    from rliable import metrics as rl  # rliable.metrics needs only numpy and scipy

    names = sorted({s.arm for s in seeds if s.success_any is not None}, key=_arm_order)
    tasks = [t for t in tasks if any(s.task == t and s.success_any is not None for s in seeds)]  # scored by some arm
    rows, mean, ci, iqms, better = [], {}, {}, {}, {}
    for task in tasks:
        row: dict[str, Any] = {"task": task}
        for arm in names:
            scored = [s for s in seeds if s.task == task and s.arm == arm and s.success_any is not None]
            for m in METRICS:
                row[f"{arm}.{m}"] = float(np.mean([getattr(s, m) for s in scored])) if scored else float("nan")
        rows.append(row)
    if DEFAULT_ARM in names and EXPERT_ARM in names:  # the tasks furthest below the scripted expert first
        rows.sort(key=lambda r: -_gap(r))
    for arm in names:
        for m in METRICS:
            key = f"{arm}.{m}"
            vals = np.array([r[key] for r in rows], dtype=float)
            vals = vals[np.isfinite(vals)]
            mean[key] = float(vals.mean()) if len(vals) else float("nan")
            ci[key] = bootstrap_ci(vals) if len(vals) else (float("nan"), float("nan"))
            runs = np.array([getattr(s, m) for s in seeds if s.arm == arm and s.success_any is not None], dtype=float)
            iqms[key] = float(rl.aggregate_iqm(runs)) if len(runs) else float("nan")
            if arm != DEFAULT_ARM and DEFAULT_ARM in names:
                x, y = _run_matrix(seeds, DEFAULT_ARM, arm, m)
                better[key] = float(rl.probability_of_improvement(x, y)) if x.size and y.size else float("nan")
    return ArmTable(names, rows, mean, ci, iqms, better, job_minutes(seeds))


def _gap(row: dict[str, Any]) -> float:
    """How far the default arm's success_any is below the scripted expert's on a task (0 where either is missing)."""
    gap = row.get(f"{EXPERT_ARM}.success_any", np.nan) - row.get(f"{DEFAULT_ARM}.success_any", np.nan)
    return float(gap) if np.isfinite(gap) else 0.0


def _run_matrix(seeds: list[SeedResult], a: str, b: str, metric: str) -> tuple[np.ndarray, np.ndarray]:
    """rliable's score matrices [runs, tasks] of two arms on the same runs: the tasks both scored, and the seeds both
    scored on every one of them — so an arm run on more seeds (e.g. the default on three, the others on one) is
    compared on the seeds they share, not pooled."""

    def scores(arm: str) -> dict[tuple[str, int], float]:
        return {
            (s.task, s.seed): float(getattr(s, metric)) for s in seeds if s.arm == arm and s.success_any is not None
        }

    sa, sb = scores(a), scores(b)
    tasks = sorted({t for t, _ in sa} & {t for t, _ in sb})
    runs = sorted(seed for seed in {s for _, s in sa} if all((t, seed) in sa and (t, seed) in sb for t in tasks))

    def matrix(sc: dict[tuple[str, int], float]) -> np.ndarray:
        return np.array([[sc[(t, seed)] for t in tasks] for seed in runs], dtype=float).reshape(len(runs), len(tasks))

    return (matrix(sa), matrix(sb)) if tasks else (np.zeros((0, 0)), np.zeros((0, 0)))


def write_report(report: SweepReport) -> SweepReport:
    """summary.csv (a row per task and the mean), summary.json (also every seed, the CIs and IQMs), report.png; with
    arms also arms.csv (a row per task and the mean, each arm's columns)."""
    folder = report.folder
    folder.mkdir(parents=True, exist_ok=True)
    with open(folder / "summary.csv", "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=list(report.rows[0]))
        w.writeheader()
        w.writerows([*report.rows, report.mean])
    report.files = [folder / "summary.csv", folder / "summary.json"]
    arms = None
    if report.arms is not None:
        a = report.arms
        with open(folder / "arms.csv", "w", newline="") as fh:
            w = csv.DictWriter(fh, fieldnames=list(a.rows[0]))
            w.writeheader()
            w.writerows(
                [
                    *a.rows,
                    {"task": "mean", **a.mean},
                    {"task": "iqm", **a.iqm},
                    {"task": "P(default > arm)", **a.improvement},
                ]
            )
        report.files.insert(1, folder / "arms.csv")
        arms = {
            "names": a.names,
            "rows": a.rows,
            "mean": a.mean,
            "ci95": a.ci95,
            "iqm": a.iqm,
            "improvement": a.improvement,
            "minutes": a.minutes,
        }
    (folder / "summary.json").write_text(
        json.dumps(
            {
                "arm": report.arm,
                "against": report.against,
                "rows": report.rows,
                "mean": report.mean,
                "ci95": report.ci95,
                "iqm": report.iqm,
                "missing": report.missing,
                "arms": arms,
                "seeds": [vars(s) for s in report.seeds],
            },
            indent=1,
            default=float,
        )
    )
    for png in (plot_report(report, folder / "report.png"), plot_tasks(report, folder / "tasks.png")):
        if png is not None:
            report.files.append(png)
    return report


def arm_curve(seeds: list[SeedResult], arm: str, metric: str) -> dict[int, dict[str, float]]:
    """online env step → task → the arm's mean `metric` over seeds: its fine-tuning evaluations, then its final
    evaluation at its step (an offline arm's is at 0); a fine-tuned arm starts from its starting agent's evaluation."""
    points: dict[int, dict[str, list[float]]] = {}
    for s in seeds:
        if s.arm != arm or s.success_any is None:
            continue
        vals = {e["env_step"]: e[metric] for e in s.evaluations}
        if s.source == "evaluate":
            vals[s.online_env_steps] = getattr(s, metric)
        if s.start is not None:
            start = next(
                (
                    b
                    for b in seeds
                    if (b.task, b.seed, b.arm) == (s.task, s.seed, s.start) and b.success_any is not None
                ),
                None,
            )
            if start is not None:
                vals[0] = getattr(start, metric)
        for step, v in vals.items():
            points.setdefault(step, {}).setdefault(s.task, []).append(float(v))
    return {step: {t: float(np.mean(v)) for t, v in by.items()} for step, by in sorted(points.items())}


def _steps_label(steps: float) -> str:
    """10000 → '10k', 1000000 → '1M': tick labels that fit."""
    for size, suffix in ((1_000_000, "M"), (1_000, "k")):
        if steps >= size:
            return f"{steps / size:g}{suffix}"
    return f"{steps:g}"


def plot_report(report: SweepReport, path: Path) -> Path | None:
    """Mean success over tasks against online env steps, one line per arm with its bootstrap 95 % CI band over tasks,
    beside the published from-scratch DCWM / TD-MPC2 mean over the same MetaWorld tasks; success_any left,
    success_final right. A fine-tuned arm starts at 0 from its pretrained agent's evaluation (the offline arm's, else
    its own step-0 row), the offline arm is a point at 0, and the prior policy (`bc`) and the scripted expert are
    levels."""
    from dcwm_pipeline.evaluation.plots import level_line, plt, reference_curves

    scored = [s for s in report.seeds if s.success_any is not None]
    if not scored:
        return None
    names = report.arms.names if report.arms is not None else [report.arm]
    tasks = sorted({s.task for s in scored})
    last = max([s.online_env_steps for s in scored] + [1000])  # linear up to the sweep's budget, log beyond
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.2), sharey=True)
    colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    for ax, metric in zip(axes, ("success_any", "success_final")):
        for i, arm in enumerate(names):
            color = colors[i % len(colors)]
            curve = arm_curve(report.seeds, arm, metric)
            if not curve:
                continue
            xs = list(curve)
            ys = [100 * float(np.mean(list(by.values()))) for by in curve.values()]
            cis = [bootstrap_ci(np.array(list(by.values()))) for by in curve.values()]
            n = max(len(by) for by in curve.values())
            tasks_n = f"{n} task{'s' if n > 1 else ''}"
            base, _, folder = arm.partition(FOLDER_SEP)
            folder = folder or (report.out.resolve().name if report.against else "")
            label = f"{ARM_LABELS.get(base, base)}{f' [{folder}]' if folder else ''} ({tasks_n})"
            if base in LEVEL_ARMS:  # what the agent is measured against: a level across the whole axis
                level_line(ax, ys[-1], color, LEVEL_ARMS[base], label)
            elif len(xs) == 1:
                ax.errorbar(
                    xs,
                    ys,
                    yerr=[[ys[0] - 100 * cis[0][0]], [100 * cis[0][1] - ys[0]]],
                    fmt="D" if xs[0] == 0 else "o",
                    color=color,
                    markersize=7,
                    capsize=4,
                    label=label,
                )
            else:
                ax.plot(xs, ys, "-o", color=color, label=label, markersize=4)
                ax.fill_between(
                    xs, [100 * c[0] for c in cis], [100 * c[1] for c in cis], color=color, alpha=0.15, linewidth=0
                )
        mw = [t.split("/", 1)[1] for t in tasks if t.startswith("mw/")]
        for method, style in (("DCWM", "g:"), ("TD-MPC2", "r:")):
            curves = [c for c in (dict(reference_curves(t).get(method, [])) for t in mw) if c]
            common = sorted(set.intersection(*(set(c) for c in curves))) if curves else []
            if common:
                ax.plot(
                    common,
                    [100 * float(np.mean([c[x] for c in curves])) for x in common],
                    style,
                    label=f"published {method}, from scratch ({len(curves)} task{'s' * (len(curves) > 1)})",
                )
        ax.set_xscale("symlog", linthresh=last, linscale=2)
        decades = [10**k for k in range(int(np.ceil(np.log10(last * 1.5))), 7)]
        ax.set_xticks([0, last, *decades], ["0", *(_steps_label(x) for x in (last, *decades))])
        ax.set_xlabel("online env steps (linear to the sweep's budget, then log)")
        ax.set_title(metric)
        ax.set_ylim(-2, 108)
        ax.grid(alpha=0.3)
    axes[0].set_ylabel(f"mean success over {len(tasks)} task{'s' * (len(tasks) > 1)} (%), 95 % CI over tasks")
    names_shown = ", ".join(tasks[:4]) + (f", … ({len(tasks)} tasks)" if len(tasks) > 4 else "")
    fig.suptitle(f"{names_shown}: success against online env steps (0 = the pretrained agent)")
    handles, labels = axes[0].get_legend_handles_labels()
    fig.legend(handles, labels, fontsize=7, loc="upper center", bbox_to_anchor=(0.5, 0.0), ncol=3)
    fig.savefig(path, dpi=110, bbox_inches="tight")
    plt.close(fig)
    return path


def plot_tasks(report: SweepReport, path: Path) -> Path | None:
    """Per task, each arm's success_any (bar) and success_final (tick), tasks in the arms table's order (furthest
    below the scripted expert first): one row per task, so 50 tasks stay readable. None with one task or one arm."""
    from dcwm_pipeline.evaluation.plots import plt

    a = report.arms
    if a is None or len(a.rows) < 2:
        return None
    colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    n, k = len(a.rows), len(a.names)
    per_task = 0.12 * max(k, 2)  # inches of each task's row
    fig, ax = plt.subplots(figsize=(8, 0.8 + per_task * n))
    height = 0.8 / k
    tick = 0.8 * height * per_task * 72  # a success_final tick as tall as its bar, in points
    for j, arm in enumerate(a.names):
        base, _, folder = arm.partition(FOLDER_SEP)
        y = np.arange(n) + (j - (k - 1) / 2) * height
        ax.barh(
            y,
            [100 * r.get(f"{arm}.success_any", np.nan) for r in a.rows],
            height=height * 0.9,
            color=colors[j % len(colors)],
            label=f"{ARM_LABELS.get(base, base)}{f' [{folder}]' if folder else ''}",
        )
        ax.plot(
            [100 * r.get(f"{arm}.success_final", np.nan) for r in a.rows],
            y,
            "|",
            color="black",
            markersize=tick,
            markeredgewidth=1.2,
        )
    ax.plot([], [], "|", color="black", label="success_final")
    ax.set_yticks(np.arange(n), [r["task"].split("/", 1)[-1] for r in a.rows], fontsize=7 if n > 20 else 9)
    ax.set_ylim(n - 0.5, -0.5)
    ax.set_xlim(0, 102)
    ax.set_xlabel("success_any (bars) and success_final (ticks), %, mean over seeds")
    order = (
        "furthest below the scripted expert first" if EXPERT_ARM in a.names and DEFAULT_ARM in a.names else "by name"
    )
    ax.set_title(f"{n} tasks, {order}", fontsize=10, pad=18)
    ax.grid(axis="x", alpha=0.3)
    ax.legend(fontsize=7, loc="lower center", bbox_to_anchor=(0.5, 1.0), ncol=min(k + 1, 4), frameon=False)
    fig.savefig(path, dpi=110, bbox_inches="tight")
    plt.close(fig)
    return path
