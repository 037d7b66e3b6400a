"""A trained DCWM agent as a collection/evaluation policy (MPPI planning or the prior policy)."""

from __future__ import annotations

from typing import Any

import numpy as np


class AgentPolicy:
    def __init__(self, agent: Any, mode: str = "mppi", explore_std: float = 0.0, source: str = "") -> None:
        self.agent, self.mode, self.explore_std, self.source = agent, mode, explore_std, source
        self.name = f"agent-{mode}"

    def reset(self, seed: int) -> None:
        """A fresh plan warm start; the planner's sampling stream is reseeded so episodes replay exactly."""
        self.agent.reset()
        self.agent.planner.seed_environments(None)
        self.agent.generator.manual_seed(_stream_seed(seed))

    def reset_batch(self, seeds: list[int]) -> None:
        """As `reset`, for episodes acted on together (`rollout_batch`): each with its own stream, seeded as alone."""
        self.agent.reset()
        self.agent.planner.seed_environments([_stream_seed(s) for s in seeds])

    def act(self, observation: np.ndarray) -> np.ndarray:
        """observation [obs_dim] → action, or [E, obs_dim] → [E, A] for a batch reset by `reset_batch`."""
        return self.agent.act(observation, mode=self.mode, explore_std=self.explore_std)

    def describe(self) -> dict[str, Any]:
        return {"policy": self.name, "checkpoint": self.source, "explore_std": self.explore_std}


def _stream_seed(seed: int) -> int:
    return int(seed) + 1_000_003
