"""One regime over seeds: the per-task table (mean over seeds, and each seed's success_any) with rliable's IQM and
P(default > arm), from the arms.csv that `dcwm sweep report` writes for each seed's folder.

Seeds are often run in folders of their own (two sweep processes side by side, or a later session adding a seed);
this pools them the way `dcwm sweep report` pools the seeds of one folder (its `arm_table`).

    python benchmarks/seeds_table.py \
        results/regimes/demos-online-seeds/arms.csv=0 results/regimes/demos-seed1=1 results/regimes/demos-seed2=2 \
        results/regimes/demos-online-seeds/default-policy.csv --arms bc,default-policy,default --write
        results/regimes/demos-seeds.csv

Each input is `ARMS_CSV=SEED` (a folder: every arms*.csv in it, one per task), or a CSV with a `seed` column (the
`--write` output, to table it again). A CSV of one arm's evaluations (columns task, seed, success_any, success_final,
return) gives the arm its file is named after: `default-policy.csv` → `default-policy`.
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
from pathlib import Path

import numpy as np

from dcwm_pipeline.sweep.report import DEFAULT_ARM, METRICS, SeedResult, _run_matrix, arm_table

ALIASES = {"final_return": ("final_return", "return")}  # older arms.csv files name the return column `return`


def read(spec: str, arms: list[str]) -> list[SeedResult]:
    """The (task, seed, arm) results of one arms.csv (its rows of tasks only)."""
    path, _, seed = spec.partition("=")
    files = sorted(Path(path).glob("arms*.csv")) if Path(path).is_dir() else [Path(path)]
    if not files or not all(f.is_file() for f in files):
        raise SystemExit(f"error: no arms.csv at {path}")
    out = []
    for f in files:
        try:
            for row in csv.DictReader(open(f)):
                if "/" not in row["task"]:  # the report's mean, IQM and probability rows
                    continue
                if "success_any" in row:  # one arm's evaluations, named by the file: <arm>.csv
                    row = {"task": row["task"], "seed": row.get("seed", "")} | {
                        f"{f.stem}.{k}": v for k, v in row.items() if k not in ("task", "seed")
                    }
                out += results(row, arms, seed)
        except (UnicodeDecodeError, csv.Error, KeyError, TypeError, ValueError) as e:
            raise SystemExit(f"error: {f} is not an arms table with task and seed ({type(e).__name__}: {e})") from None
    return out


def results(row: dict[str, str], arms: list[str], seed: str) -> list[SeedResult]:
    """The arms' results in one row of an arms table."""
    out = []
    for arm in arms:
        values = {}
        for m in METRICS:
            col = next((f"{arm}.{c}" for c in ALIASES.get(m, (m,)) if row.get(f"{arm}.{c}") not in (None, "")), None)
            values[m] = float(row[col]) if col else None
        if values["success_any"] is not None:
            out.append(SeedResult(row["task"], int(seed or row["seed"]), arm, **values))
    return out


def pct(x: float) -> str:
    return f"{100 * x:.0f}"


def cell(row: dict, arm: str) -> str:
    a, f, r = (row[f"{arm}.{m}"] for m in METRICS)
    return "–" if np.isnan(a) else f"{pct(a)} / {pct(f)} ({r:,.0f})"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("inputs", nargs="+", help="ARMS_CSV=SEED or FOLDER=SEED, or a CSV with a seed column")
    ap.add_argument("--arms", default=f"bc,{DEFAULT_ARM}", help="arms to table, comma-separated, in column order")
    ap.add_argument(
        "--tasks",
        help="only these tasks, in this order (comma-separated; default: all, as first read). "
        "P(default > arm) counts the seeds scored on every task tabled, so table the tasks that share seeds",
    )
    ap.add_argument(
        "--runs-as-tasks",
        action="store_true",
        help="each (task, seed) its own row, one run each: P(default > arm) then pairs the runs themselves, for runs "
        "that share no seed across tasks (e.g. a regime's weakest runs)",
    )
    ap.add_argument("--write", type=Path, help="also write the pooled runs, one row per (task, seed)")
    args = ap.parse_args()
    arms = args.arms.split(",")
    unique: dict[tuple[str, int, str], SeedResult] = {}
    for s in (s for spec in args.inputs for s in read(spec, arms)):
        unique.setdefault((s.task, s.seed, s.arm), s)  # a run in two inputs counts once, as the first gives it
    seeds = list(unique.values())
    if args.runs_as_tasks:
        seeds = [dataclasses.replace(s, task=f"{s.task}@{s.seed}", seed=0) for s in seeds]
    tasks = args.tasks.split(",") if args.tasks else list(dict.fromkeys(s.task for s in seeds))
    seeds = [s for s in seeds if s.task in tasks]
    table = arm_table(seeds, tasks)
    index = {(s.task, s.seed, s.arm): s for s in seeds}
    first, last = arms[0], DEFAULT_ARM if DEFAULT_ARM in arms else arms[-1]

    def any_pct(task: str, seed: int, arm: str) -> str:
        return pct(index[(task, seed, arm)].success_any) if (task, seed, arm) in index else "–"

    print("| task | seeds | " + " | ".join(arms) + f" | per seed: {first} → {last} (success_any) |")
    print("|---" * (len(arms) + 3) + "|")
    for row in table.rows:
        t = row["task"]
        runs = sorted({k for (task, k, arm) in index if task == t and arm in (first, last)})
        trail = ", ".join(f"{any_pct(t, k, first)} → {any_pct(t, k, last)}" for k in runs)
        print(
            f"| {t.removeprefix('mw/')} | {','.join(map(str, runs))} | "
            + " | ".join(cell(row, a) for a in arms)
            + f" | {trail} |"
        )
    means = {f"{a}.{m}": table.mean[f"{a}.{m}"] for a in arms for m in METRICS}
    print(
        f"| **mean of {len(table.rows)} tasks** ({sum(1 for s in seeds if s.arm == last)} runs) | | "
        + " | ".join(cell(means, a) for a in arms)
        + " | |"
    )
    print()
    for m in METRICS:
        iqm = ", ".join(f"{a} {table.iqm[f'{a}.{m}']:.3g}" for a in arms)
        better = ", ".join(
            f"> {a} {table.improvement[f'{a}.{m}']:.2f}" for a in arms if f"{a}.{m}" in table.improvement
        )
        print(f"- {m}: IQM {iqm}" + (f"; P({DEFAULT_ARM} {better})" if better else ""))
    for a in (a for a in arms if a != DEFAULT_ARM and f"{a}.success_any" in table.improvement):
        x, _ = _run_matrix(seeds, DEFAULT_ARM, a, "success_any")
        print(
            f"- P({DEFAULT_ARM} > {a}) counts {x.shape[0]} seed(s) × {x.shape[1]} task(s): the seeds both arms scored "
            "on every task tabled"
        )
    if args.write:
        args.write.parent.mkdir(parents=True, exist_ok=True)
        with open(args.write, "w", newline="") as fh:
            w = csv.writer(fh)
            w.writerow(["task", "seed"] + [f"{a}.{m}" for a in arms for m in METRICS])
            for t in tasks:
                for k in sorted({s.seed for s in seeds if s.task == t}):
                    w.writerow(
                        [t, k]
                        + [
                            ("" if (t, k, a) not in index else getattr(index[(t, k, a)], m))
                            for a in arms
                            for m in METRICS
                        ]
                    )
        print(f"\nwrote {args.write}")


if __name__ == "__main__":
    main()
