"""`dcwm sweep` on Ray with 2 workers against the same jobs one by one in one process, side by side.

A 2-task × 2-seed grid of collect → pretrain → finetune (tiny preset, small budgets), each side in a fresh
process (imports, and Ray's start-up and shutdown, included), then the speed-up and Ray's overhead:

    python benchmarks/sweep_speedup.py                     # ≈ 6 min on 2 quiet cores
    python benchmarks/sweep_speedup.py --json benchmarks/results/sweep_speedup.json

- speed-up = wall clock sequential / wall clock on Ray (2 workers, one job per CPU, one torch thread each)
- overhead per job = (Ray's wall clock − sequential / 2) / jobs: what the Ray side loses against a perfect 2× split,
  per job (Ray's start-up and shutdown, two workers' imports, scheduling, a chain's waits, the cores' contention);
  and the round trip of an empty Ray task with the sweep's options (num_cpus=1, runtime_env, retries).
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

GRID = {
    "tasks": ["mw/reach-v3", "mw/push-v3"],
    "seeds": [0, 1],
    "stages": ["collect", "pretrain", "finetune"],
    "preset": "tiny",
    "collect": {"episodes": 20},
    "pretrain": {"steps": 1000},
    "finetune": {"steps": 2000, "eval_every": 2000, "eval_episodes": 2, "checkpoint_every": 2000},
}


def side(mode: str, out: Path) -> dict:
    """One side, in this (fresh) process: returns wall clock, the jobs' own seconds, and Ray's empty-task latency."""
    t0 = time.perf_counter()
    from dcwm_pipeline.sweep.runner import run_sequential, run_sweep
    from dcwm_pipeline.sweep.spec import build_spec

    spec = build_spec(GRID)
    result: dict = {}
    if mode == "ray":
        import ray

        ray.init(address="local", num_cpus=2, include_dashboard=False, log_to_driver=False, logging_level="ERROR")
        result["ray_init_s"] = time.perf_counter() - t0
        t = time.perf_counter()
        run = run_sweep(spec, out, workers=2)
        result["grid_s"] = time.perf_counter() - t

        @ray.remote
        def empty(x):
            return x

        opts = {
            "num_cpus": 1,
            "max_retries": 2,
            "retry_exceptions": True,
            "runtime_env": {"env_vars": {"OMP_NUM_THREADS": "1"}},
        }
        ray.get([empty.options(**opts).remote(i) for i in range(20)])  # warm
        t = time.perf_counter()
        for i in range(50):
            ray.get(empty.options(**opts).remote(i))
        result["empty_task_ms"] = (time.perf_counter() - t) / 50 * 1000
        ray.shutdown()
    else:
        t = time.perf_counter()
        run = run_sequential(spec, out)
        result["grid_s"] = time.perf_counter() - t
    bad = [(j.job.key, j.state, j.error) for j in run.jobs if j.state != "done"]
    if bad:
        raise SystemExit(f"jobs did not finish: {bad}")
    result.update(
        wall_s=time.perf_counter() - t0, jobs=len(run.jobs), job_s={j.job.key: j.record["seconds"] for j in run.jobs}
    )
    return result


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--side", choices=["ray", "seq"], help=argparse.SUPPRESS)  # one side, in a child process
    parser.add_argument("--out", default=None, help=argparse.SUPPRESS)
    parser.add_argument("--json", default=None, help="also write the numbers to this JSON file")
    parser.add_argument(
        "--ray-niceness",
        dest="niceness_0",
        action="store_false",
        help="keep Ray's own worker niceness (15) instead of 0, the sequential side's",
    )
    args = parser.parse_args()
    os.environ["OMP_NUM_THREADS"] = "1"
    if args.side:
        print(json.dumps(side(args.side, Path(args.out))))
        return
    root = Path(tempfile.mkdtemp(prefix="sweep_speedup_"))
    load = os.getloadavg()[0]
    sides = {}
    try:
        for name in ("seq", "ray"):
            t = time.perf_counter()
            # Ray starts its workers at nice 15 (its `worker_niceness`); at 0 here, so that both sides compete for
            # the cores at the same priority as everything else on the machine.
            env = {**os.environ, "OMP_NUM_THREADS": "1", **({"RAY_worker_niceness": "0"} if args.niceness_0 else {})}
            proc = subprocess.run(
                [sys.executable, __file__, "--side", name, "--out", str(root / name)],
                capture_output=True,
                text=True,
                env=env,
            )
            if proc.returncode != 0:
                raise SystemExit(f"{name} failed:\n{proc.stderr[-2000:]}")
            sides[name] = json.loads(proc.stdout.strip().splitlines()[-1])
            sides[name]["process_s"] = time.perf_counter() - t
    finally:
        shutil.rmtree(root, ignore_errors=True)
    seq, ray_ = sides["seq"], sides["ray"]
    jobs = ray_["jobs"]
    busy = sum(ray_["job_s"].values())
    overhead_ms = (ray_["process_s"] - seq["process_s"] / 2) / jobs * 1000
    speedup = seq["process_s"] / ray_["process_s"]
    print(
        f"grid: {len(GRID['tasks'])} tasks × {len(GRID['seeds'])} seeds × {'+'.join(GRID['stages'])} = {jobs} jobs, "
        f"preset tiny; 1-min load average before: {load:.2f} on {os.cpu_count()} CPUs; Ray workers at nice "
        f"{0 if args.niceness_0 else 15}"
    )
    print(f"{'':34}{'sequential, 1 process':>24}{'Ray, 2 workers':>18}")
    print(f"{'wall clock (process, s)':34}{seq['process_s']:>24.1f}{ray_['process_s']:>18.1f}")
    print(f"{'the grid alone (s)':34}{seq['grid_s']:>24.1f}{ray_['grid_s']:>18.1f}")
    print(f"{'jobs own seconds (sum)':34}{sum(seq['job_s'].values()):>24.1f}{busy:>18.1f}")
    print(
        f"speed-up: {speedup:.2f}× (the grid alone, Ray started: {seq['grid_s'] / ray_['grid_s']:.2f}×)   Ray "
        f"start-up {ray_['ray_init_s']:.1f} s; overhead per job {overhead_ms:.0f} ms (Ray's wall − sequential/2, over "
        f"{jobs} jobs); an empty Ray task's round trip {ray_['empty_task_ms']:.1f} ms"
    )
    if args.json:
        Path(args.json).write_text(
            json.dumps(
                {
                    "grid": GRID,
                    "load_before": load,
                    "speedup": speedup,
                    "ray_worker_niceness": 0 if args.niceness_0 else 15,
                    "overhead_per_job_ms": overhead_ms,
                    **{f"{k}_side": v for k, v in sides.items()},
                },
                indent=1,
            )
        )


if __name__ == "__main__":
    main()
