"""The policy interface used for collection and evaluation."""

from __future__ import annotations

from typing import Any, Protocol

import numpy as np


class Policy(Protocol):
    """Maps an observation to an action in [-1, 1]; reseeded at every episode so episodes replay exactly."""

    name: str

    def reset(self, seed: int) -> None: ...

    def act(self, observation: np.ndarray) -> np.ndarray: ...

    def describe(self) -> dict[str, Any]:
        """What a dataset records so the data can be regenerated (name, noise, …)."""
        ...
