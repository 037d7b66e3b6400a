"""What `evaluate --log-model` costs: the same evaluation (same checkpoint, seeds, process) with and without it,
side by side, alternating; the ratio of wall-clock times and the model log's bytes per episode. Also prints the
logs' summary (surprise, accuracy, reward error and how often the predicted reward moves against the real one).

    python benchmarks/model_log_overhead.py --checkpoint runs/reach-paper --episodes 5 --out /tmp/model_log_overhead
"""

from __future__ import annotations

import argparse
import json
import time
import warnings
from pathlib import Path

import numpy as np

warnings.filterwarnings("ignore")


def main() -> None:
    from dcwm_pipeline.agent.model_log import read_model_log
    from dcwm_pipeline.evaluation.evaluate import EvaluateConfig, evaluate

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--checkpoint", required=True)
    parser.add_argument("--episodes", type=int, default=5)
    parser.add_argument("--repeats", type=int, default=2, help="alternating pairs (plain, logged)")
    parser.add_argument("--video-size", type=int, default=256)
    parser.add_argument("--out", default="/tmp/model_log_overhead")
    args = parser.parse_args()

    times: dict[bool, list[float]] = {False: [], True: []}
    results = {}
    for _ in range(args.repeats):
        for log_model in (False, True):
            cfg = EvaluateConfig(
                checkpoint=args.checkpoint,
                episodes=args.episodes,
                baselines=False,
                log_model=log_model,
                video_size=args.video_size,
                out=f"{args.out}/{'logged' if log_model else 'plain'}",
                overwrite=True,
                device="cpu",
            )
            t0 = time.perf_counter()
            info = evaluate(cfg)
            times[log_model].append(time.perf_counter() - t0)
            results[log_model] = info
    same = [{k: v for k, v in e.items() if k != "model_log"} for e in results[True]["episodes"]] == results[False][
        "episodes"
    ]
    paths = [Path(results[True]["out"]) / e["model_log"] for e in results[True]["episodes"]]
    sizes = [p.stat().st_size for p in paths]
    plain, logged = np.median(times[False]), np.median(times[True])
    print(f"{args.checkpoint}: {args.episodes} episodes, {args.repeats} alternating pairs, images {args.video_size} px")
    print(
        f"evaluate {plain:.1f} s, with --log-model {logged:.1f} s: ratio {logged / plain:.2f}x (all: plain "
        f"{[round(t, 1) for t in times[False]]}, logged {[round(t, 1) for t in times[True]]}); same results: {same}"
    )
    print(f"model log: {np.mean(sizes) / 1e6:.2f} MB per episode ({min(sizes)}–{max(sizes)} bytes)")
    # the post-episode work alone (predictions in one pass + writing the file), redone on the logged episodes
    from dcwm_pipeline.agent import load_agent
    from dcwm_pipeline.agent.model_log import log_episode
    from dcwm_pipeline.envs import make_env

    agent, spec = load_agent(args.checkpoint, device="cpu"), make_env(results[True]["task"]).spec
    t0 = time.perf_counter()
    for p in paths:
        log_episode(
            Path(args.out) / "again" / p.name, agent, read_model_log(p).episode, [], spec, "corner2", {}, overwrite=True
        )
    per_episode = logged / args.episodes
    print(
        f"post-episode logging (predictions + write, no plan): {(time.perf_counter() - t0) / len(paths):.2f} s per "
        f"episode, of {per_episode:.1f} s per logged episode"
    )
    for p in paths:
        s = read_model_log(p).summary()
        print(json.dumps({"file": p.name, **{k: round(v, 3) for k, v in s.items()}}))


if __name__ == "__main__":
    main()
