"""The one environment interface every suite implements, and its configuration."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import ClassVar, Protocol

import numpy as np

from dcwm_pipeline.config import Settings, setting


@dataclass(frozen=True)
class EnvConfig(Settings):
    """Episode protocol. Defaults per suite live in `configs/env/<suite>.yaml`.

    `max_env_steps` counts simulator steps; the agent sees one step per `action_repeat` of them.
    """

    KIND: ClassVar[str] = "an environment protocol setting (--env on collect, finetune and evaluate, configs/env/)"
    CHANNEL: ClassVar[str] = "--env"

    action_repeat: int = setting(2, low=1, high=1000)
    max_env_steps: int = setting(200, low=1, high=1_000_000)
    goal_observable: bool = True  # MetaWorld: goal position is part of the observation
    randomize_each_reset: bool = True  # MetaWorld: object/goal positions re-sampled at every reset
    terminate_on_success: bool = False

    @property
    def episode_length(self) -> int:
        """Agent steps per episode."""
        return math.ceil(self.max_env_steps / self.action_repeat)


@dataclass(frozen=True)
class EnvSpec:
    """What a policy, a dataset and a model need to know about an environment."""

    env_id: str  # e.g. "mw/reach-v3" or "dmc/walker-walk"
    suite: str  # "metaworld" | "dmc"
    task: str
    obs_dim: int
    act_dim: int
    episode_length: int  # agent steps
    action_repeat: int
    control_freq: float  # agent steps per simulated second
    cameras: tuple[str, ...]
    has_success: bool


@dataclass(frozen=True)
class StepResult:
    observation: np.ndarray  # float32 [obs_dim]
    reward: float
    terminated: bool
    truncated: bool
    success: bool


class Env(Protocol):
    """A seeded, headless-renderable control environment with actions in [-1, 1]."""

    spec: EnvSpec
    config: EnvConfig

    def reset(self, seed: int) -> np.ndarray: ...

    def step(self, action: np.ndarray) -> StepResult: ...

    def render(self, camera: str, size: int | tuple[int, int] = 128) -> np.ndarray: ...

    def close(self) -> None: ...
