"""dcwm's collector against a bare environment loop over the same MetaWorld task and scripted expert.

Both sides run the same protocol (goal observable, seeded re-randomised resets, action repeat 2, 100 agent
steps per episode, no images). The bare loop keeps nothing; the collector builds canonical episodes and
writes them to disk. Runs alternate (bare, hdf5, mcap, both, bare, …) so machine noise hits all sides
alike; the median of each is reported, with ratios to the bare loop. Target: hdf5 ratio ≥ 0.9.

    python benchmarks/collect_overhead.py [--task reach-v3] [--episodes 40] [--repeats 3]
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
import time
import warnings

import numpy as np

warnings.filterwarnings("ignore")


def bare_loop(task: str, episodes: int, action_repeat: int = 2, env_steps: int = 200) -> float:
    """Agent steps per second of the plainest loop over the raw MetaWorld env and its expert."""
    from metaworld.env_dict import ALL_V3_ENVIRONMENTS_GOAL_OBSERVABLE
    from metaworld.policies import ENV_POLICY_MAP

    env = ALL_V3_ENVIRONMENTS_GOAL_OBSERVABLE[f"{task}-goal-observable"](seed=0)
    env._freeze_rand_vec = False
    env.seeded_rand_vec = True
    expert = ENV_POLICY_MAP[task]()
    steps = 0
    start = time.perf_counter()
    for seed in range(episodes):
        env.seed(seed)
        obs, _ = env.reset()
        for _ in range(env_steps // action_repeat):
            action = np.clip(expert.get_action(obs), -1.0, 1.0)
            for _ in range(action_repeat):
                obs, _, _, _, _ = env.step(action)
            steps += 1
    return steps / (time.perf_counter() - start)


def collector(task: str, episodes: int, formats: tuple[str, ...]) -> float:
    """Agent steps per second of `dcwm collect`: from the first reset until every file is closed (building the
    environment is left out, as it is for the bare loop)."""
    from dcwm_pipeline.collect import CollectConfig, collect

    with tempfile.TemporaryDirectory() as out:
        result = collect(
            CollectConfig(task=f"mw/{task}", policy="scripted", episodes=episodes, formats=formats, out=out)
        )
        return result.steps / result.seconds


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--task", default="reach-v3")
    parser.add_argument("--episodes", type=int, default=40)
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()

    sides = {
        "bare loop": lambda: bare_loop(args.task, args.episodes),
        "dcwm hdf5": lambda: collector(args.task, args.episodes, ("hdf5",)),
        "dcwm mcap": lambda: collector(args.task, args.episodes, ("mcap",)),
        "dcwm hdf5+mcap": lambda: collector(args.task, args.episodes, ("hdf5", "mcap")),
    }
    collector(args.task, 2, ("hdf5", "mcap"))  # warm imports and caches outside the timings
    rates: dict[str, list[float]] = {name: [] for name in sides}
    for _ in range(args.repeats):
        for name, run in sides.items():
            rates[name].append(run())
    bare = statistics.median(rates["bare loop"])
    print(
        f"mw/{args.task}, scripted expert, {args.episodes} episodes x 100 agent steps (action repeat 2), median of "
        f"{args.repeats} alternating runs"
    )
    print(f"{'side':<16}{'agent steps/s':>14}{'env steps/s':>13}{'ratio':>8}")
    for name, values in rates.items():
        rate = statistics.median(values)
        print(f"{name:<16}{rate:>14.0f}{2 * rate:>13.0f}{rate / bare:>8.3f}")


if __name__ == "__main__":
    main()
