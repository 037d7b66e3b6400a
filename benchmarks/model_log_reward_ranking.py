"""Does a model log show the reward head's ranking failure? Predicted against real reward after the real one peaks.

Give evaluation folders written by `dcwm evaluate --log-model` (e.g. the same checkpoint and seeds with --mode mppi and
--mode policy); per folder, means over its episodes:

    python benchmarks/model_log_reward_ranking.py runs/reach-paper-mppi runs/reach-paper-policy
"""

from __future__ import annotations

import argparse
import warnings
from pathlib import Path

import numpy as np

warnings.filterwarnings("ignore", category=RuntimeWarning)  # the prior policy has no planner: its J columns are NaN


def main() -> None:
    from dcwm_pipeline.agent.model_log import read_model_log

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("folders", nargs="+")
    args = parser.parse_args()
    for folder in args.folders:
        rows = []
        paths = sorted(Path(folder, "videos").glob("*.mcap"))
        for path in paths:
            log = read_model_log(path)
            pred, real = log["reward.predicted"], log["reward.real"]
            peak = int(np.argmax(real))
            dp, dr = np.diff(pred[peak:]), np.diff(real[peak:])
            falling = dr < -1e-3
            s = log.summary()
            rows.append(
                [
                    s["reward_corr"],
                    s["reward_mae"],
                    real[peak:].mean(),
                    pred[peak:].mean(),
                    np.mean(dp[falling] > 0) if falling.any() else np.nan,
                    s["surprise_mean"],
                    s["next_code_acc"],
                    np.nanmean(log["value.planner_return"] - log["value.return_to_go"]),
                ]
            )
        r = np.nanmean(np.array(rows, dtype=float), axis=0) if rows else [np.nan] * 8
        mode = read_model_log(paths[0]).info.get("mode") if paths else "?"
        print(
            f"{folder} ({mode}, {len(rows)} episodes): corr(predicted, real reward) {r[0]:+.2f}, reward MAE "
            f"{r[1]:.2f}; after the real reward's peak: real {r[2]:.2f}, predicted {r[3]:.2f}, predicted rising at "
            f"{r[4]:.0%} of the steps where the real one falls; surprise {r[5]:.2f}, next-code accuracy {r[6]:.0%}; "
            f"best J − real return-to-go {r[7]:+.1f}"
        )


if __name__ == "__main__":
    main()
