"""Offline-to-online on many MetaWorld tasks with the defaults a user gets: a thin wrapper over `dcwm sweep`.

It runs configs/sweep/offline-to-online.yaml with the sweep runner and summarises it with the sweep report. Per task
and seed (every stage skipped when already done in --out, so a killed run resumes where it stopped):

    collect   50 scripted + 50 noisy-scripted (σ = 0.3) episodes, from seeds seed·100000 + [0, 50) and + [1000, 1050)
    pretrain  `dcwm pretrain` defaults (recipe offline-to-online, preset small)
    offline   arm `offline`: `dcwm evaluate` of the pretrained agent (MPPI, beside its prior policy and the scripted
              expert on the same seeds), --eval-episodes episodes
    finetune  arm `default`: `dcwm finetune --checkpoint` defaults for --online-steps env steps, evaluated every
              --eval-every, then `dcwm evaluate` of the fine-tuned agent

Evaluation seeds (10,000,000 + k) are never data seeds. Jobs run on a local Ray at one CPU and one torch thread each
(--workers). The report (a table per task, the mean over tasks with its bootstrap 95 % CI and IQM, each arm's columns,
report.png beside the published from-scratch curves) is printed and written to <out>/report/, and copied with
every job's record (jobs.json) and the grid (sweep.yaml) into --results, which is kept in the repository.

    python benchmarks/offline_to_online.py --tasks drawer-close-v3,button-press-v3,push-v3,hammer-v3,sweep-into-v3,\\
        pick-place-v3,coffee-pull-v3,assembly-v3 --seeds 0 --online-steps 10000 --workers 2 --out runs/bench/o2o
    python benchmarks/offline_to_online.py --summarize --out runs/bench/o2o

The same grid with the CLI: dcwm sweep --file configs/sweep/offline-to-online.yaml --arms offline,default
--set finetune.steps=10000 --set finetune.eval_every=5000 ... --out runs/bench/o2o
"""

from __future__ import annotations

import argparse
import json
import shutil
from pathlib import Path
from typing import Any

SWEEP_FILE = "sweep/offline-to-online.yaml"  # under dcwm_pipeline.config.CONFIGS_DIR


def sweep_values(args: argparse.Namespace) -> dict[str, Any]:
    """The flags as sweep keys (dotted: a stage's option) over the sweep file's."""
    from dcwm_pipeline.config import parse_overrides

    values: dict[str, Any] = {"seeds": args.seeds}
    if args.tasks:
        values["tasks"] = [t if "/" in t else f"mw/{t}" for t in (s.strip() for s in args.tasks.split(",")) if t]
    if args.online_steps > 0:
        values.update(
            {
                "finetune.steps": args.online_steps,
                "finetune.eval_every": args.eval_every,
                "finetune.checkpoint_every": args.eval_every,
                "finetune.eval_episodes": args.eval_episodes,
                # the offline arm evaluates the pretrained agent; the fine-tuned one's baselines would repeat it
                "arms": {"offline": None, "default": {"evaluate": {"baselines": False}}},
            }
        )
        if args.finetune_set:
            values["finetune.overrides"] = parse_overrides(args.finetune_set)
    else:  # the offline stages only
        values.update({"stages": ["collect", "pretrain", "evaluate"], "arms": ["offline"]})
    values["evaluate.episodes"] = args.eval_episodes
    if args.pretrain_steps:
        values["pretrain.steps"] = args.pretrain_steps
    return {**values, **parse_overrides(args.sweep_set)}


def keep_results(out: Path, results: Path) -> None:
    """The report, the grid and every job's record (paths relative to the sweep folder) into `results`."""
    results.mkdir(parents=True, exist_ok=True)
    for f in sorted((out / "report").iterdir()):
        shutil.copy2(f, results / f.name)
    shutil.copy2(out / "sweep.yaml", results / "sweep.yaml")
    records = [json.loads(p.read_text()) for p in sorted(out.glob("*/*/*/*/done"))]
    text = json.dumps(records, indent=1).replace(f"{out.resolve()}/", "")
    (results / "jobs.json").write_text(text)
    print(f"results: {results}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--tasks",
        default=None,
        help="comma-separated MetaWorld tasks (bare names or mw/<task>) [default: the sweep file's 8]",
    )
    parser.add_argument("--seeds", default="0")
    parser.add_argument("--online-steps", type=int, default=10_000, help="0: the offline stages only")
    parser.add_argument("--eval-every", type=int, default=5_000)
    parser.add_argument("--eval-episodes", type=int, default=10)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument(
        "--out", default="runs/bench/offline_to_online", help="the sweep folder (data, checkpoints, records)"
    )
    parser.add_argument(
        "--results",
        default=str(Path(__file__).parent / "results" / "offline_to_online"),
        help="where the report, sweep.yaml and jobs.json are copied",
    )
    parser.add_argument("--summarize", action="store_true", help="only report the finished jobs in --out")
    parser.add_argument(
        "--pretrain-steps", type=int, default=None, help="[default: pretrain's own, by data size] (smoke checks)"
    )
    parser.add_argument(
        "--finetune-set",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="an agent setting for the online stage only (e.g. to fine-tune existing checkpoints otherwise)",
    )
    parser.add_argument(
        "--set",
        dest="sweep_set",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="any key of the sweep file, as `dcwm sweep --set` (e.g. preset=tiny, collect.episodes=5); wins "
        "over the flags above",
    )
    args = parser.parse_args()

    from dcwm_pipeline.cli.common import guarded
    from dcwm_pipeline.cli.sweep import print_report

    from dcwm_pipeline.config import CONFIGS_DIR
    from dcwm_pipeline.sweep.report import build_report, write_report
    from dcwm_pipeline.sweep.runner import run_sweep
    from dcwm_pipeline.sweep.spec import load_spec

    out, results = Path(args.out), Path(args.results)

    def run() -> None:
        if not args.summarize:
            spec = load_spec(CONFIGS_DIR / SWEEP_FILE, sweep_values(args), out)
            sweep = run_sweep(spec, out, args.workers, on_update=_print_finished({}))
            print(
                f"{len(sweep.jobs)} jobs in {sweep.seconds:.0f} s: {sweep.count('done')} run, "
                f"{sweep.count('skipped')} already done, {sweep.count('failed')} failed, {sweep.count('blocked')} not "
                "started (upstream failed)",
                flush=True,
            )
        print_report(write_report(build_report(out)))
        keep_results(out, results)
        if not args.summarize and (sweep.failed or sweep.count("blocked")):
            raise SystemExit(1)

    guarded(run)  # a user error is one line and exit 2, as with `dcwm sweep`


def _print_finished(seen: dict[str, str]) -> Any:
    def on_update(run: Any) -> None:
        for j in run.jobs:
            if j.state != seen.get(j.job.key) and j.state in ("done", "failed", "blocked"):
                why = f": {j.error}" + (f" (log: {j.log})" if j.log else "") if j.error else ""
                secs = f" in {j.record['seconds']:.0f} s" if j.record else ""
                print(f"{j.state} {j.job.key}{secs}{why}", flush=True)
            seen[j.job.key] = j.state

    return on_update


if __name__ == "__main__":
    main()
