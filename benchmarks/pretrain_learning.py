"""Does offline pretraining learn? Collect scripted + noisy-scripted data, pretrain, evaluate with no online data.

For each task: 50 scripted + 50 noisy-scripted (σ = 0.3) episodes, `dcwm pretrain` for --steps updates of
the chosen preset, then held-out next-code accuracy / reward error and the success rate of the MPPI agent
and of the prior policy over 20 evaluation episodes (seeds --eval-seed…, default 10_000, never in the data). Protocol:
MetaWorld v3, action repeat 2, 100 agent steps per episode.

Planners evaluated: the prior policy; MPPI with the checkpoint's (published) settings; and MPPI inside a trust
region of --trust-radius around the prior policy's trajectory (the offline recipe, `mppi_trust_radius`).
--set passes agent settings to pretraining; --runs TASK=RUN_DIR evaluates an existing run instead.

    python benchmarks/pretrain_learning.py --tasks reach-v3,push-v3 --steps 12000 \
        --set gamma=0.95 --set reward_input=next_code --out runs/bench/pretrain_learning
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import json
import time
import warnings
from pathlib import Path

warnings.filterwarnings("ignore")


def main() -> None:
    from dcwm_pipeline.agent import load_agent
    from dcwm_pipeline.agent.policy import AgentPolicy
    from dcwm_pipeline.envs import make_env
    from dcwm_pipeline.rollout import rollout

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--tasks", default="reach-v3,push-v3")
    parser.add_argument("--steps", type=int, default=3000)
    parser.add_argument("--preset", default="small")
    parser.add_argument("--episodes", type=int, default=50, help="episodes per data source")
    parser.add_argument("--eval-episodes", type=int, default=20)
    parser.add_argument("--recipe", default="offline-to-online")
    parser.add_argument("--out", default="runs/bench/pretrain_learning")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--set", dest="agent_set", action="append", default=[], help="agent setting for pretraining")
    parser.add_argument("--trust-radius", type=float, default=0.2)
    parser.add_argument("--eval-seed", type=int, default=10_000, help="first evaluation seed (data seeds are < 2,000)")
    parser.add_argument("--runs", default="", help="TASK=RUN_DIR,… : evaluate these runs, skip collect and pretrain")
    args = parser.parse_args()
    from dcwm_pipeline.config import parse_overrides

    existing = dict(item.split("=", 1) for item in args.runs.split(",") if item)

    out = Path(args.out)
    results = {}
    for task in args.tasks.split(","):
        if task in existing:
            run_dir, train_s = Path(existing[task]), float("nan")
            with open(run_dir / "metrics.csv", newline="") as fh:
                m = [r for r in csv.DictReader(fh) if r["heldout_next_code_acc"]][-1]
            m = {k: float(v) for k, v in m.items() if v}
        else:
            run_dir, m, train_s = _collect_and_pretrain(args, out, task, parse_overrides(args.agent_set))
        print(
            f"[{task}] held-out next-code acc {m['heldout_next_code_acc']:.3f} (horizon "
            f"{m['heldout_horizon_code_acc']:.3f}), reward MAE {m['heldout_reward_mae']:.3f}, Q {m['q_mean']:.1f}",
            flush=True,
        )
        agent = load_agent(run_dir, device="cpu")
        env = make_env(f"mw/{task}")
        row = {
            "run_dir": str(run_dir),
            "pretrain_seconds": train_s,
            **{k: m[k] for k in ("heldout_next_code_acc", "heldout_horizon_code_acc", "heldout_reward_mae", "q_mean")},
        }
        trained = agent.cfg.planner
        trust = dataclasses.replace(
            trained, mppi_trust_radius=args.trust_radius, mppi_init_std=args.trust_radius, mppi_mean_init="policy"
        )
        for name, mode, planner_cfg in (
            ("policy", "policy", trained),
            ("mppi", "mppi", trained),
            ("mppi_trust", "mppi", trust),
        ):
            agent.planner.cfg = planner_cfg
            t1 = time.perf_counter()
            eps = [rollout(env, AgentPolicy(agent, mode), args.eval_seed + i) for i in range(args.eval_episodes)]
            row[f"{name}_success_any"] = sum(e.success_any for e in eps) / len(eps)
            row[f"{name}_success_final"] = sum(e.success_final for e in eps) / len(eps)
            row[f"{name}_return"] = sum(e.total_return for e in eps) / len(eps)
            row[f"{name}_ms_per_action"] = 1000 * (time.perf_counter() - t1) / sum(e.length for e in eps)
            print(
                f"[{task}] {name}: success_any {row[f'{name}_success_any']:.0%}, success_final "
                f"{row[f'{name}_success_final']:.0%}, return {row[f'{name}_return']:.0f} "
                f"({row[f'{name}_ms_per_action']:.1f} ms/action)",
                flush=True,
            )
        results[task] = row
    out.mkdir(parents=True, exist_ok=True)
    (out / "results.json").write_text(json.dumps(results, indent=2))
    print(json.dumps(results, indent=2))


def _collect_and_pretrain(args: argparse.Namespace, out: Path, task: str, overrides: dict) -> tuple[Path, dict, float]:
    from dcwm_pipeline.collect import CollectConfig, collect
    from dcwm_pipeline.training.offline import PretrainConfig, pretrain

    data_dir = out / task / "data"
    paths = []
    for noise, seed in ((0.0, 0), (0.3, 1000)):
        cfg = CollectConfig(
            task=f"mw/{task}",
            policy="scripted",
            episodes=args.episodes,
            seed=seed,
            noise=noise,
            formats=("hdf5",),
            out=str(data_dir),
            overwrite=True,
        )
        r = collect(cfg)
        paths.append(str(r.paths[0]))
        print(f"[{task}] collected {r.episodes} episodes noise={noise}: success_any {r.success_rate:.0%}", flush=True)
    t0 = time.perf_counter()
    res = pretrain(
        PretrainConfig(
            datasets=tuple(paths),
            preset=args.preset,
            steps=args.steps,
            out=str(out / task / "run"),
            seed=args.seed,
            overwrite=True,
            recipe=args.recipe,
            log_every=100,
            eval_every=500,
            overrides=overrides,
        )
    )
    train_s = time.perf_counter() - t0
    print(f"[{task}] pretrain {args.steps} steps in {train_s:.0f} s ({args.steps / train_s:.1f} updates/s)", flush=True)
    return res.run_dir, res.metrics, train_s


if __name__ == "__main__":
    main()
