"""A trained DCWM agent as a collection/evaluation policy (planning, or the prior policy alone)."""

from __future__ import annotations

from typing import Any

import numpy as np


def agent_policy(info: Any, spec: Any, planner: dict[str, Any] | None = None, given: str | None = None) -> AgentPolicy:
    """The trained DCWM agent of the checkpoint `info` (read_checkpoint_info of `given`) acting its own way (its `plan`)
    in `spec`'s environment (a multi-task agent: for that task, which must be in its vocabulary), with `planner`
    settings other than its checkpoint's (--plan), on the CPU (collection runs many at once)."""
    from dcwm_pipeline.agent.agent import load_agent

    info.check_fits(spec, given)
    info.check_acts_for(spec.env_id, given)
    agent = load_agent(info, "cpu")
    if planner:
        agent.set_planner(**planner)
    return AgentPolicy(agent, source=str(info.path), task=spec.env_id if agent.tasks is not None else None)


class AgentPolicy:
    def __init__(
        self,
        agent: Any,
        mode: str | None = None,
        explore_std: float = 0.0,
        source: str = "",
        task: int | str | None = None,
    ) -> None:
        if mode is None:  # the agent's own way: its planner, or its prior policy alone (its `plan` setting)
            from dcwm_pipeline.agent.agent import own_mode

            mode = own_mode(agent.cfg)
        self.agent, self.mode, self.explore_std, self.source = agent, mode, explore_std, source
        # The task it acts for (a multi-task agent's embedding row; checked now, not at the first step).
        self.task = None if task is None and getattr(agent, "tasks", None) is None else agent.task_index(task)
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
        return self.agent.act(observation, mode=self.mode, explore_std=self.explore_std, task=self.task)

    def act_recorded(self, observation: np.ndarray) -> tuple[np.ndarray, Any]:
        """As `act`, with the plan's record (agent.planners.PlanRecord; None acting with the policy)."""
        return self.agent.act_recorded(
            observation, mode=self.mode, explore_std=self.explore_std, record=True, task=self.task
        )

    def describe(self) -> dict[str, Any]:
        out = {"policy": self.name, "checkpoint": self.source, "explore_std": self.explore_std}
        if self.task is not None:
            out["task"] = self.agent.tasks.ids[self.task]
        return out


def _stream_seed(seed: int) -> int:
    return int(seed) + 1_000_003
