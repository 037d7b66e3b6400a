"""Uniform random actions: the exploration baseline and the seed episodes of online training."""

from __future__ import annotations

from typing import Any

import numpy as np


class RandomPolicy:
    name = "random"

    def __init__(self, act_dim: int, seed: int = 0) -> None:
        self.act_dim = act_dim
        self._rng = np.random.default_rng(seed)

    def reset(self, seed: int) -> None:
        self._rng = np.random.default_rng(seed)

    def act(self, observation: np.ndarray) -> np.ndarray:
        return self._rng.uniform(-1.0, 1.0, self.act_dim).astype(np.float32)

    def describe(self) -> dict[str, Any]:
        return {"policy": self.name}
