"""How concentrated return weighting makes behaviour cloning on a dataset: the effective number of episodes
(Σw)² / Σw² under each weighting, for datasets given as groups (one group per regime and task).

    python benchmarks/return_weights.py --group weak/push runs/sweep/weak/mw/push-v3/0/collect/*.hdf5 \
        --group expert/push runs/sweep/expert/mw/push-v3/0/collect/*.hdf5

`ratio:T` is dcwm's (`bc_return_temperature` T: exp((R / R_best − 1) / T)); `std:T` the AWR-style alternative
exp((R − R_best) / (T · std R)), which follows the spread of the returns rather than their level.
"""

from __future__ import annotations

import argparse

import numpy as np

from dcwm_pipeline.agent.agent import return_weights
from dcwm_pipeline.data.sources import load_datasets


def effective_episodes(w: np.ndarray) -> float:
    return float(w.sum() ** 2 / (w**2).sum())


def weights(kind: str, temperature: float, returns: np.ndarray) -> np.ndarray:
    if kind == "ratio":
        w = return_weights(returns, np.full(len(returns), returns.max()), temperature)
        return np.ones(len(returns)) if w is None else w
    return np.exp((returns - returns.max()) / (temperature * returns.std() + 1e-8))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--group",
        nargs="+",
        action="append",
        required=True,
        metavar=("NAME", "DATASET"),
        help="a name, then its dataset files",
    )
    parser.add_argument("--weightings", default="ratio:0.2,ratio:0.1,std:0.5,std:1")
    args = parser.parse_args()
    kinds = [(k, float(t)) for k, t in (w.split(":") for w in args.weightings.split(","))]
    print(
        f"{'group':<24} {'episodes':>8} {'return mean ± std':>18} " + " ".join(f"{k}:{t:g}".rjust(10) for k, t in kinds)
    )
    for name, *paths in args.group:
        returns = np.array([ep.rewards.sum() for ep in load_datasets(paths).episodes], np.float64)
        row = " ".join(f"{effective_episodes(weights(k, t, returns)):10.0f}" for k, t in kinds)
        print(f"{name:<24} {len(returns):>8} {returns.mean():>10.0f} ± {returns.std():<6.0f} {row}")


if __name__ == "__main__":
    main()
