"""DeepMind Control Suite tasks (`dmc/<domain>-<task>`), flattened observations, actions in [-1, 1]."""

from __future__ import annotations

import numpy as np

from dcwm_pipeline.envs.base import EnvConfig, EnvSpec, StepResult
from dcwm_pipeline.envs.rendering import OffscreenRenderer
from dcwm_pipeline.errors import DcwmError


def task_names() -> list[str]:
    """All suite tasks as '<domain>-<task>', e.g. 'walker-walk'."""
    from dm_control import suite

    return sorted(f"{d}-{t}" for d, t in suite.ALL_TASKS)


class DMControlEnv:
    """One DMC task; our own step counter owns the time limit so action repeat and length are configurable."""

    def __init__(self, task: str, config: EnvConfig) -> None:
        from dm_control import suite

        if config.action_repeat < 1 or config.max_env_steps < 1:
            raise DcwmError("action_repeat and max_env_steps must be positive")
        domain, _, name = task.partition("-")
        self._env = suite.load(domain, name, task_kwargs={"random": 0, "time_limit": float("inf")})
        spec = self._env.action_spec()
        self._low = spec.minimum.astype(np.float64)
        self._high = spec.maximum.astype(np.float64)
        self._obs_keys = list(self._env.observation_spec())
        obs_dim = int(sum(int(np.prod(s.shape)) for s in self._env.observation_spec().values()))
        physics = self._env.physics
        self._renderer = OffscreenRenderer(physics.model.ptr, physics.data.ptr)
        self.config = config
        self.task = task
        self.spec = EnvSpec(
            env_id=f"dmc/{task}",
            suite="dmc",
            task=task,
            obs_dim=obs_dim,
            act_dim=int(spec.shape[0]),
            episode_length=config.episode_length,
            action_repeat=config.action_repeat,
            control_freq=1.0 / (self._env.control_timestep() * config.action_repeat),
            cameras=tuple(c for c in self._renderer.camera_names if c),
            has_success=False,
        )
        self._env_steps = 0

    def _flatten(self, observation: dict) -> np.ndarray:
        return np.concatenate([np.asarray(observation[k], dtype=np.float32).ravel() for k in self._obs_keys])

    def reset(self, seed: int) -> np.ndarray:
        self._env.task._random = np.random.RandomState(int(seed))
        self._env_steps = 0
        return self._flatten(self._env.reset().observation)

    def step(self, action: np.ndarray) -> StepResult:
        action = np.asarray(action, dtype=np.float64)
        if action.shape != (self.spec.act_dim,):
            raise DcwmError(f"action has shape {action.shape}, {self.spec.env_id} expects ({self.spec.act_dim},)")
        if not np.all(np.isfinite(action)):
            raise DcwmError(f"non-finite action {action.tolist()} for {self.spec.env_id}")
        if self._env_steps >= self.config.max_env_steps:
            raise DcwmError("episode is over: call reset() before step()")
        scaled = self._low + (np.clip(action, -1.0, 1.0) + 1.0) * 0.5 * (self._high - self._low)
        reward, terminated = 0.0, False
        for _ in range(min(self.config.action_repeat, self.config.max_env_steps - self._env_steps)):
            ts = self._env.step(scaled)
            reward += float(ts.reward or 0.0)
            self._env_steps += 1
            if ts.last() and ts.discount == 0.0:  # a true terminal state, not a time limit
                terminated = True
                break
        truncated = (not terminated) and self._env_steps >= self.config.max_env_steps
        return StepResult(self._flatten(ts.observation), reward, terminated, truncated, False)

    def render(self, camera: str | None = None, size: int | tuple[int, int] = 128) -> np.ndarray:
        return self._renderer.render(camera or self.spec.cameras[0], size)

    def close(self) -> None:
        self._renderer.close()
        self._env.close()
