"""A dcwm environment as a gymnasium one, for other libraries' loops and readers.

Two users: the model-free peers' online loops (SB3, d3rlpy), which get their episodes seeded as dcwm's fine-tuning
seeds them, and datasets dcwm writes in Minari's format, whose env spec names `make_gymnasium_env` as its entry
point, so `MinariDataset.recover_environment()` (and readers built on it, such as d3rlpy's `get_minari`) rebuild
the environment the data came from, with its protocol.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import gymnasium as gym
import numpy as np

from dcwm_pipeline.envs import make_env
from dcwm_pipeline.envs.base import Env

ENTRY_POINT = "dcwm_pipeline.envs.gymnasium_env:make_gymnasium_env"


class GymnasiumEnv(gym.Env):
    """`env` behind gymnasium's API: Box spaces, success in `info`.

    Episode seeds: the one `reset(seed=…)` passes, else `seed_of(episode index)` where given, else drawn from
    gymnasium's own `np_random` (seeded by the first `reset(seed=…)`). `on_step(reward, success, done)` hears every
    step, so a library's loop can be logged as dcwm logs its own."""

    metadata = {"render_modes": ["rgb_array"]}

    def __init__(
        self,
        env: Env,
        seed_of: Callable[[int], int] | None = None,
        on_step: Callable[[float, bool, bool], None] | None = None,
        render_mode: str | None = None,
    ) -> None:
        spec = env.spec
        self.env, self.seed_of, self.on_step, self.episodes = env, seed_of, on_step, 0
        self.render_mode = render_mode
        self.observation_space = gym.spaces.Box(-np.inf, np.inf, (spec.obs_dim,), np.float32)
        self.action_space = gym.spaces.Box(-1.0, 1.0, (spec.act_dim,), np.float32)

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        super().reset(seed=seed)
        if seed is None:
            seed = self.seed_of(self.episodes) if self.seed_of is not None else int(self.np_random.integers(2**31 - 1))
        obs = self.env.reset(int(seed))
        self.episodes += 1
        return np.asarray(obs, np.float32), {}

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        s = self.env.step(np.asarray(action, np.float32))
        if self.on_step is not None:
            self.on_step(float(s.reward), bool(s.success), bool(s.terminated or s.truncated))
        return (
            np.asarray(s.observation, np.float32),
            float(s.reward),
            bool(s.terminated),
            bool(s.truncated),
            {"success": bool(s.success)},
        )

    def render(self) -> np.ndarray:
        return self.env.render(self.env.spec.cameras[0] if self.env.spec.cameras else "corner2")

    def close(self) -> None:
        self.env.close()


def make_gymnasium_env(env_id: str, render_mode: str | None = None, **protocol: Any) -> GymnasiumEnv:
    """The gymnasium entry point of a dcwm dataset's env spec: `env_id` (e.g. "mw/reach-v3") with its protocol
    (`EnvConfig` fields, as the dataset records them)."""
    return GymnasiumEnv(make_env(env_id, **protocol), render_mode=render_mode)
