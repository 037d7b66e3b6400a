"""Distil the published MetaWorld learning curves (../shared/reference-results) into the small table of facts
that `dcwm evaluate` plots against: mean success over seeds per task, method and env step.

    python scripts/make_reference_table.py ../shared/reference-results dcwm_pipeline/evaluation/reference_mw_success.csv
"""

import sys
from pathlib import Path

import pandas as pd


def main(src: str, dst: str) -> None:
    frames = []
    for name, method in (("mw-dcmpc.csv", "DCWM"), ("tdmpc2.csv", "TD-MPC2")):
        df = pd.read_csv(Path(src) / name)
        df = df[df["env"].str.startswith("mw-")]
        df = df.assign(method=method, task=df["env"].str[3:] + "-v3")
        frames.append(
            df.groupby(["task", "method", "env_step"], as_index=False).agg(
                success=("episode_success", "mean"), seeds=("seed", "nunique")
            )
        )
    table = pd.concat(frames).sort_values(["task", "method", "env_step"])
    table["env_step"] = table["env_step"].astype(int)
    table.to_csv(dst, index=False, float_format="%.4f")
    print(f"{len(table)} rows, {table['task'].nunique()} tasks -> {dst}")


if __name__ == "__main__":
    main(*sys.argv[1:3])
