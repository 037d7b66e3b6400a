"""Two processes, one output: the same command started twice, the second after a random offset, N times per case.

Prints, per case, the exit codes seen, how often work ran twice, and how often a file was lost or mixed (a dataset
that does not validate or lacks episodes, a run folder with two writers' logs or a checkpoint short of its steps).

    python benchmarks/claim_races.py --reps 20 --out /tmp/races
    python benchmarks/claim_races.py --reps 3 --out /tmp/races-old --python /tmp/old/.venv/bin/python   # another
    checkout
"""

from __future__ import annotations

import argparse
import collections
import csv
import json
import os
import random
import shutil
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path

ENV = {**os.environ, "OMP_NUM_THREADS": "1", "COLUMNS": "200"}


def start(python: str, args: list[str]) -> subprocess.Popen:
    return subprocess.Popen(
        [python, "-m", "dcwm_pipeline.cli.app", *map(str, args)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=ENV,
        start_new_session=True,
    )


def pair(python: str, args: list[str], offset: float) -> list[tuple[int, str, str]]:
    """The command twice, the second `offset` seconds after the first; each one's exit code, stdout and stderr."""
    first = start(python, args)
    time.sleep(offset)
    second = start(python, args)
    out = []
    for proc in (first, second):
        stdout, stderr = proc.communicate(timeout=600)
        out.append((proc.returncode, stdout, stderr))
        try:
            os.killpg(proc.pid, 9)  # what a sweep's Ray left
        except ProcessLookupError:
            pass
    return out


def validates(python: str, path: Path, episodes: int) -> bool:
    res = subprocess.run(
        [python, "-m", "dcwm_pipeline.cli.app", "datasets", "inspect", "--json", str(path)],
        capture_output=True,
        text=True,
        env=ENV,
    )
    try:
        summary = json.loads(res.stdout)
    except json.JSONDecodeError:
        return False
    return res.returncode == 0 and summary["valid"] and summary["complete"] and summary["episodes"] == episodes


def step_column_ok(metrics: Path, key: str, last: int) -> bool:
    """One writer's metrics.csv: the step column strictly increasing, ending at `last`, every row whole."""
    if not metrics.is_file():
        return False
    with open(metrics, newline="") as fh:
        rows = list(csv.reader(fh))
    header, body = rows[0], rows[1:]
    if any(len(r) != len(header) for r in body):
        return False
    steps = [int(float(r[header.index(key)])) for r in body]
    return steps == sorted(set(steps)) and steps[-1] == last


def case_pretrain(python: str, root: Path, rep: int, offset: float, data: Path) -> tuple[list, int, bool]:
    out = root / f"pretrain-{rep}"
    res = pair(
        python,
        [
            "pretrain",
            "--dataset",
            data,
            "--preset",
            "tiny",
            "--steps",
            40,
            "--prior-steps",
            5,
            "--log-every",
            10,
            "--out",
            out,
        ],
        offset,
    )
    ran = sum(code == 0 for code, _, _ in res)
    state = out / "checkpoints" / "last" / "state.json"
    ok = (
        len(list(out.glob("events.out.tfevents.*"))) <= 1
        and step_column_ok(out / "metrics.csv", "step", 40)
        and state.is_file()
        and json.loads(state.read_text())["step"] == 40
    )
    return res, ran, ok


def case_finetune_resume(
    python: str, root: Path, rep: int, offset: float, agent: Path, started: Path
) -> tuple[list, int, bool]:
    out = root / f"finetune-{rep}"
    shutil.copytree(started, out, symlinks=True)
    res = pair(
        python,
        [
            "finetune",
            "--checkpoint",
            agent,
            "--task",
            "mw/reach-v3",
            "--steps",
            600,
            "--eval-every",
            100000,
            "--checkpoint-every",
            200,
            "--resume",
            "--out",
            out,
        ],
        offset,
    )
    ran = sum(code == 0 and " is complete: " not in stdout for code, stdout, _ in res)
    state = json.loads((out / "checkpoints" / "last" / "state.json").read_text())
    ok = step_column_ok(out / "metrics.csv", "env_step", 600) and state["extra"]["env_steps"] == 600
    return res, ran, ok


def case_collect(python: str, root: Path, rep: int, offset: float) -> tuple[list, int, bool]:
    out = root / f"collect-{rep}"
    res = pair(python, ["collect", "--task", "mw/reach-v3", "--episodes", 3, "--name", "mine", "--out", out], offset)
    return res, sum(code == 0 for code, _, _ in res), validates(python, out / "mine.hdf5", 3)


def case_sweep(python: str, root: Path, rep: int, offset: float) -> tuple[list, int, bool]:
    out = root / f"sweep-{rep}"
    res = pair(
        python,
        [
            "sweep",
            "--tasks",
            "mw/reach-v3",
            "--seeds",
            "0,1",
            "--stages",
            "collect,pretrain",
            "--preset",
            "tiny",
            "--set",
            "collect.episodes=2",
            "--set",
            "pretrain.steps=20",
            "--set",
            "pretrain.prior_steps=5",
            "--workers",
            1,
            "--out",
            out,
        ],
        offset,
    )
    ran = 0
    for _, stdout, _ in res:
        line = next((x for x in stdout.splitlines() if " jobs in " in x), None)
        ran += int(line.split(": ")[1].split(" run")[0]) if line else 0
    ok = all(validates(python, out / f"mw/reach-v3/{s}/collect/reach-v3_scripted.hdf5", 2) for s in (0, 1))
    return res, ran, ok


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--reps", type=int, default=20)
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument(
        "--python", default=sys.executable, help="the interpreter whose dcwm runs (another checkout's venv)"
    )
    ap.add_argument("--cases", default="collect,pretrain,finetune,sweep")
    ap.add_argument(
        "--max-offset", type=float, default=1.5, help="the second process starts U(0, this) s after the first"
    )
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    rng = random.Random(args.seed)
    root = args.out
    root.mkdir(parents=True, exist_ok=True)
    py = args.python

    def dcwm(*cli: object) -> None:
        subprocess.run([py, "-m", "dcwm_pipeline.cli.app", *map(str, cli)], check=True, env=ENV, capture_output=True)

    data = root / "setup" / "data" / "reach-v3_scripted.hdf5"
    if not data.exists():
        dcwm("collect", "--episodes", 3, "--out", data.parent)
    agent, started = root / "setup" / "agent", root / "setup" / "ft200"
    if "finetune" in args.cases and not started.exists():
        dcwm("pretrain", "--dataset", data, "--preset", "tiny", "--steps", 20, "--prior-steps", 5, "--out", agent)
        dcwm(
            "finetune",
            "--checkpoint",
            agent,
            "--task",
            "mw/reach-v3",
            "--steps",
            200,
            "--eval-every",
            100000,
            "--checkpoint-every",
            200,
            "--out",
            started,
        )
    cases: dict[str, Callable[[int, float], tuple[list, int, bool]]] = {
        "collect": lambda rep, off: case_collect(py, root, rep, off),
        "pretrain": lambda rep, off: case_pretrain(py, root, rep, off, data),
        "finetune": lambda rep, off: case_finetune_resume(py, root, rep, off, agent, started),
        "sweep": lambda rep, off: case_sweep(py, root, rep, off),
    }
    once = {"collect": 1, "pretrain": 1, "finetune": 1, "sweep": 4}  # the work one run of the command does
    print(
        f"{'case':<10} {'reps':>4}  {'exit codes (first+second)':<28} {'work ran twice':>14} "
        f"{'files lost or mixed':>20} {'s/rep':>6}"
    )
    for name in args.cases.split(","):
        codes: collections.Counter[str] = collections.Counter()
        twice = lost = 0
        t0 = time.perf_counter()
        refusals: collections.Counter[str] = collections.Counter()
        for rep in range(args.reps):
            res, ran, ok = cases[name](rep, rng.uniform(0, args.max_offset))
            codes["+".join(str(c) for c, _, _ in res)] += 1
            twice += ran > once[name]
            lost += not ok
            for code, _, stderr in res:
                if code == 2:
                    line = (stderr.strip().splitlines() or [""])[-1]
                    refusals[
                        "in use by"
                        if "is in use by" in line
                        else "already exists"
                        if "already exists" in line
                        else line[:60]
                    ] += 1
        shown = ", ".join(f"{k}: {v}" for k, v in sorted(codes.items()))
        print(
            f"{name:<10} {args.reps:>4}  {shown:<28} {twice:>14} {lost:>20} "
            f"{(time.perf_counter() - t0) / args.reps:>6.1f}" + (f"   refusals: {dict(refusals)}" if refusals else ""),
            flush=True,
        )


if __name__ == "__main__":
    main()
