"""One arm's evaluations per (task, seed) from a sweep folder, as the CSV that `seeds_table.py` reads
(task, seed, success_any, success_final, return, online_env_steps, core_seconds: every job of the run).

    python benchmarks/arm_seeds.py runs/sweep/weak-peers --arm rlpd --write results/regimes/weak-peers/rlpd.csv
"""

from __future__ import annotations

import argparse
import csv
from pathlib import Path

from dcwm_pipeline.sweep.report import build_report


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("folder", type=Path, help="a sweep folder (its sweep.yaml and jobs)")
    ap.add_argument("--arm", required=True, help="the arm whose runs to write")
    ap.add_argument("--write", type=Path, required=True, help="the CSV to write")
    args = ap.parse_args()
    if not (args.folder / "sweep.yaml").is_file():
        raise SystemExit(f"error: {args.folder} is not a sweep folder (no sweep.yaml)")
    seeds = [s for s in build_report(args.folder).seeds if s.arm == args.arm and s.success_any is not None]
    if not seeds:
        raise SystemExit(f"error: no scored runs of arm {args.arm!r} in {args.folder}")
    args.write.parent.mkdir(parents=True, exist_ok=True)
    with open(args.write, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["task", "seed", "success_any", "success_final", "return", "online_env_steps", "core_seconds"])
        for s in sorted(seeds, key=lambda s: (s.task, s.seed)):
            ret = "" if s.final_return is None else round(s.final_return, 1)
            w.writerow(
                [
                    s.task,
                    s.seed,
                    s.success_any,
                    s.success_final,
                    ret,
                    s.online_env_steps,
                    round(sum(s.seconds.values()), 1),
                ]
            )
    print(f"{len(seeds)} runs of {args.arm} → {args.write}")


if __name__ == "__main__":
    main()
