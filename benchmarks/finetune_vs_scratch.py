"""Does pretraining pay off online? The same agent fine-tuned from a pretrained checkpoint vs trained from
scratch, for the same online budget, evaluated with the same seeds.

Runs `dcwm finetune --checkpoint CKPT` and `dcwm finetune --from-scratch` (same preset, seed and budget)
as two processes side by side (one thread each, so neither is starved), then prints success_any /
success_final at each evaluation, the final difference, and the wall-clock cost of each.

    python benchmarks/finetune_vs_scratch.py --checkpoint runs/bench/pretrain_learning/push-v3/run \
        --task mw/push-v3 --steps 10000 --seeds 0 --out runs/bench/finetune_vs_scratch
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
    parser.add_argument("--checkpoint", required=True)
    parser.add_argument("--task", default="mw/push-v3")
    parser.add_argument("--steps", type=int, default=10_000, help="online env steps for each run")
    parser.add_argument("--seeds", default="0")
    parser.add_argument("--eval-every", type=int, default=2_500)
    parser.add_argument("--eval-episodes", type=int, default=5)
    parser.add_argument("--out", default="runs/bench/finetune_vs_scratch")
    parser.add_argument("--set", dest="agent_set", action="append", default=[],
                        help="an agent setting given to both runs, e.g. --set explore_episodes=50")
    args = parser.parse_args()
    from dcwm_pipeline.config import to_dict
    from dcwm_pipeline.model import load_agent_config
    from dcwm_pipeline.training.checkpoint import read_checkpoint_info

    ckpt_cfg = to_dict(read_checkpoint_info(args.checkpoint).config)
    preset = ckpt_cfg["preset"]
    preset_cfg = to_dict(load_agent_config(preset))
    # the scratch agent gets exactly the checkpoint's settings (preset plus whatever --set it was trained with)
    same_agent = [f"--set={k}={v}" for k, v in ckpt_cfg.items() if preset_cfg[k] != v and k != "bc_alpha"]
    out = Path(args.out)
    jobs = {}
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    for seed in args.seeds.split(","):
        common = ["--task", args.task, "--steps", str(args.steps), "--seed", seed, "--eval-every", str(args.eval_every),
                  "--eval-episodes", str(args.eval_episodes), "--checkpoint-every", str(args.steps), "--overwrite",
                  *[f"--set={kv}" for kv in args.agent_set]]
        for kind, extra in (("finetuned", ["--checkpoint", args.checkpoint]), ("scratch", ["--from-scratch", "--preset", preset, *same_agent])):
            run_dir = out / f"{kind}_seed{seed}"
            cmd = [sys.executable, "-m", "dcwm_pipeline.cli.app", "finetune", *extra, *common, "--out", str(run_dir)]
            jobs[(kind, seed)] = (subprocess.Popen(cmd, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE), run_dir)
    results: dict[str, dict] = {}
    for (kind, seed), (proc, run_dir) in jobs.items():
        _, err = proc.communicate()
        if proc.returncode != 0:
            raise SystemExit(f"{kind} seed {seed} failed: {err.decode()[-2000:]}")
        with open(run_dir / "metrics.csv", newline="") as fh:
            all_rows = list(csv.DictReader(fh))
        rows = [r for r in all_rows if r["eval_success_any"]]
        results[f"{kind}_seed{seed}"] = {
            "curve": [(int(r["env_step"]), float(r["eval_success_any"]), float(r["eval_success_final"]), float(r["eval_return"]))
                      for r in rows],
            "seconds": float(all_rows[-1]["elapsed_s"]),  # the run's own clock, not when we got round to collecting it
        }
    print(f"{args.task}, {args.steps} online env steps, preset {preset}, eval {args.eval_episodes} episodes every {args.eval_every}")
    for name, r in results.items():
        curve = ", ".join(f"{s}: {a:.0%}/{f:.0%} (return {ret:.0f})" for s, a, f, ret in r["curve"])
        print(f"{name:<18} {r['seconds'] / 60:5.1f} min   success_any/final at env step  {curve}")
    (out / "results.json").write_text(json.dumps(results, indent=2))


if __name__ == "__main__":
    main()
