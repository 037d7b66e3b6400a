"""Aggregate episode results the way papers report them: success_any (DCWM, MetaWorld) and success_final
(TD-MPC2), returns, and a bootstrap 95% interval for the success rate."""

from __future__ import annotations

from typing import Any

import numpy as np


def bootstrap_ci(
    values: np.ndarray, seed: int = 0, resamples: int = 10_000, level: float = 0.95
) -> tuple[float, float]:
    """Percentile bootstrap interval of the mean of `values`."""
    values = np.asarray(values, dtype=np.float64)
    if len(values) == 0:
        return (0.0, 0.0)
    rng = np.random.default_rng(seed)
    means = values[rng.integers(0, len(values), (resamples, len(values)))].mean(1)
    lo, hi = np.quantile(means, [(1 - level) / 2, 1 - (1 - level) / 2])
    return (float(lo), float(hi))


def aggregate(episodes: list[dict[str, Any]], seed: int = 0) -> dict[str, Any]:
    s_any = np.array([e["success_any"] for e in episodes], dtype=np.float64)
    s_final = np.array([e["success_final"] for e in episodes], dtype=np.float64)
    returns = np.array([e["return"] for e in episodes], dtype=np.float64)
    return {
        "success_any": float(s_any.mean()) if len(s_any) else 0.0,
        "success_final": float(s_final.mean()) if len(s_final) else 0.0,
        "return_mean": float(returns.mean()) if len(returns) else 0.0,
        "return_std": float(returns.std()) if len(returns) else 0.0,
        "success_any_ci95": list(bootstrap_ci(s_any, seed)),
        "episodes": len(episodes),
    }


def wilson_ci(successes: int, episodes: int, z: float = 1.959964) -> tuple[float, float]:
    """Wilson score 95 % interval of a success rate: from a mean and an episode count alone (what metrics.csv keeps of
    an in-loop evaluation), and, unlike a bootstrap, not [1, 1] when a few episodes all succeed."""
    if episodes <= 0:
        return (0.0, 1.0)
    p, n = successes / episodes, episodes
    centre = (p + z * z / (2 * n)) / (1 + z * z / n)
    half = z * np.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / (1 + z * z / n)
    return (float(max(0.0, centre - half)), float(min(1.0, centre + half)))
