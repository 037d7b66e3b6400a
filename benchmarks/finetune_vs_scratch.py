"""Does pretraining pay off online? The same agent fine-tuned from a pretrained checkpoint vs trained from
scratch, for the same online budget, evaluated with the same seeds.

Runs `dcwm finetune --checkpoint CKPT` and `dcwm finetune --from-scratch` (same preset, seed and budget)
as two processes side by side (one thread each, so neither is starved), then prints success_any /
success_final at each evaluation, the mean over seeds, the final difference, the wall-clock cost of each, and
plots the curves to OUT/finetune_vs_scratch.png.

    python benchmarks/finetune_vs_scratch.py --checkpoint runs/bench/pretrain_learning/push-v3/run \
        --task mw/push-v3 --steps 10000 --seeds 0 --out runs/bench/finetune_vs_scratch

Seeds run in separate invocations (one pair fills two cores) are pooled afterwards with
`--summarize A/results.json B/results.json --out DIR`.
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import subprocess
import sys
from pathlib import Path


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--checkpoint", help="the pretrained run or checkpoint to fine-tune")
    parser.add_argument("--task", default="mw/push-v3")
    parser.add_argument("--steps", type=int, default=10_000, help="online env steps for each run")
    parser.add_argument("--seeds", default="0")
    parser.add_argument("--eval-every", type=int, default=2_500)
    parser.add_argument("--eval-episodes", type=int, default=5)
    parser.add_argument("--out", default="runs/bench/finetune_vs_scratch")
    parser.add_argument(
        "--set",
        dest="agent_set",
        action="append",
        default=[],
        help="an agent setting given to both runs, e.g. --set explore_episodes=50",
    )
    parser.add_argument(
        "--summarize", nargs="+", metavar="RESULTS_JSON", help="pool earlier results.json files (runs nothing)"
    )
    args = parser.parse_args()
    out = Path(args.out)
    if args.summarize:
        try:
            saved = [json.loads(Path(path).read_text()) for path in args.summarize]
            keys = {(s["task"], s["steps"]) for s in saved}
            pooled = pool(saved)
        except (OSError, ValueError, TypeError, KeyError, AttributeError) as err:
            raise SystemExit(
                f"--summarize: not a results.json of this benchmark ({type(err).__name__}: {err})"
            ) from None
        if len(keys) > 1:
            raise SystemExit(
                "--summarize: the results are for different tasks or budgets; pool one (task, steps) at a time"
            )
        report(saved[0]["task"], saved[0]["steps"], pooled, out)
        return
    if not args.checkpoint:
        parser.error("--checkpoint is required unless --summarize is given")
    from dcwm_pipeline.agent import load_agent_config
    from dcwm_pipeline.agent.checkpoint import read_checkpoint_info
    from dcwm_pipeline.config import to_dict

    ckpt_cfg = to_dict(read_checkpoint_info(args.checkpoint).config)
    preset, recipe = ckpt_cfg["preset"], ckpt_cfg["recipe"]
    base_cfg = to_dict(load_agent_config(preset, recipe=recipe))
    # the scratch agent gets exactly the checkpoint's settings (preset and recipe plus whatever --set it was trained
    # with)
    same_agent = [f"--set={k}={v}" for k, v in ckpt_cfg.items() if base_cfg[k] != v]
    jobs = {}
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    for seed in args.seeds.split(","):
        common = [
            "--task",
            args.task,
            "--steps",
            str(args.steps),
            "--seed",
            seed,
            "--eval-every",
            str(args.eval_every),
            "--eval-episodes",
            str(args.eval_episodes),
            "--checkpoint-every",
            str(args.steps),
            "--overwrite",
            *[f"--set={kv}" for kv in args.agent_set],
        ]
        for kind, extra in (
            ("finetuned", ["--checkpoint", args.checkpoint]),
            ("scratch", ["--from-scratch", "--recipe", recipe, "--preset", preset, *same_agent]),
        ):
            run_dir = out / f"{kind}_seed{seed}"
            cmd = [sys.executable, "-m", "dcwm_pipeline.cli.app", "finetune", *extra, *common, "--out", str(run_dir)]
            jobs[(kind, seed)] = (
                subprocess.Popen(cmd, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE),
                run_dir,
            )
    results: dict[str, dict] = {}
    for (kind, seed), (proc, run_dir) in jobs.items():
        _, err = proc.communicate()
        if proc.returncode != 0:
            raise SystemExit(f"{kind} seed {seed} failed: {err.decode()[-2000:]}")
        results[f"{kind}_seed{seed}"] = run_result(run_dir)
    print(f"preset {preset}, eval {args.eval_episodes} episodes every {args.eval_every}")
    (out / "results.json").write_text(
        json.dumps(
            {
                "task": args.task,
                "steps": args.steps,
                "checkpoint": args.checkpoint,
                "set": args.agent_set,
                "eval_episodes": args.eval_episodes,
                "runs": results,
            },
            indent=2,
        )
    )
    report(args.task, args.steps, results, out)


def pool(saved: list[dict]) -> dict[str, dict]:
    """All runs of several results.json in one dict. Runs made with --set settings that not every file shares
    become kinds of their own, "finetuned [mppi_trust_radius=0.2]_seed0", so different recipes are not averaged."""
    common = set.intersection(*(set(s.get("set", [])) for s in saved))
    pooled: dict[str, dict] = {}
    for s in saved:
        extra = [kv for kv in s.get("set", []) if kv not in common]
        for name, run in s["runs"].items():
            kind, seed = name.rsplit("_seed", 1)
            key = f"{kind} [{', '.join(extra)}]_seed{seed}" if extra else name
            if key in pooled:
                raise SystemExit(f"--summarize: {key} is in two of the files")
            pooled[key] = run
    return pooled


def run_result(run_dir: Path) -> dict:
    """A finished finetune run's evaluation curve [(env_step, success_any, success_final, return)] and wall clock."""
    with open(run_dir / "metrics.csv", newline="") as fh:
        all_rows = list(csv.DictReader(fh))
    rows = [r for r in all_rows if r["eval_success_any"]]
    return {
        "curve": [
            (int(r["env_step"]), float(r["eval_success_any"]), float(r["eval_success_final"]), float(r["eval_return"]))
            for r in rows
        ],
        "seconds": float(all_rows[-1]["elapsed_s"]),  # the run's own clock, not when we got round to collecting it
    }


def report(task: str, steps: int, results: dict[str, dict], out: Path) -> None:
    """Each run's curve, then per kind the mean over seeds at each evaluation and at the end, and a plot."""
    from dcwm_pipeline.evaluation.plots import mean_curve, plot_finetune_vs_scratch, runs_by_kind

    print(f"{task}, {steps} online env steps")
    for name, r in results.items():
        curve = ", ".join(f"{s}: {a:.0%}/{f:.0%} (return {ret:.0f})" for s, a, f, ret in r["curve"])
        print(f"{name:<18} {r['seconds'] / 60:5.1f} min   success_any/final at env step  {curve}")
    final: dict[str, tuple[float, float, float, float]] = {}
    kinds = runs_by_kind(results)
    for kind, runs in sorted(kinds.items()):
        means = mean_curve([r["curve"] for r in runs])
        curve = ", ".join(f"{s:.0f}: {a:.0%}/{f:.0%} (return {ret:.0f})" for s, a, f, ret in means)
        minutes = sum(r["seconds"] for r in runs) / len(runs) / 60
        print(f"{kind + ' mean':<18} {minutes:5.1f} min   {len(runs)} seeds: {curve}")
        final[kind] = (means[-1][1], means[-1][2], means[-1][3], minutes)
    for ft, (fa, ff, fr, fm) in final.items():
        if not ft.startswith("finetuned"):
            continue
        # each recipe against plain scratch and against scratch with the same recipe
        for sc in dict.fromkeys(["scratch", ft.replace("finetuned", "scratch", 1)]):
            if sc in final:
                sa, sf, sr, sm = final[sc]
                name = "fine-tuned minus scratch" if (ft, sc) == ("finetuned", "scratch") else f"{ft} minus {sc}"
                print(
                    f"at the end, {name}: success_any {fa - sa:+.0%}, success_final {ff - sf:+.0%}, return "
                    f"{fr - sr:+.0f}; wall clock {fm - sm:+.1f} min per run ({fm / sm - 1:+.0%})"
                )
    out.mkdir(parents=True, exist_ok=True)
    print(f"plot: {plot_finetune_vs_scratch(task, results, out / 'finetune_vs_scratch.png')}")


if __name__ == "__main__":
    main()
