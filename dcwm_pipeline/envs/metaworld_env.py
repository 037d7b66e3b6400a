"""MetaWorld v3 tasks (`mw/<task>-v3`) under the published DCWM/TD-MPC2 protocol.

The gymnasium `Meta-World/MT1` entry point only cycles through 50 pre-sampled task variations and ignores
`reset(seed=…)`, so we build the goal-observable class directly, unfreeze its random vector, and seed its
generator on every reset: episode `seed` then fixes object and goal positions exactly.
"""

from __future__ import annotations

import numpy as np

from dcwm_pipeline.envs.base import EnvConfig, EnvSpec, StepResult
from dcwm_pipeline.envs.rendering import OffscreenRenderer
from dcwm_pipeline.errors import DcwmError

# These cameras are mounted upside down in MetaWorld's scene; their raw images come out rotated 180°.
FLIPPED_CAMERAS = ("corner", "corner2", "corner3", "corner4")


def task_names() -> list[str]:
    """All 50 MetaWorld v3 task names, e.g. 'reach-v3'."""
    from metaworld.env_dict import ALL_V3_ENVIRONMENTS

    return sorted(ALL_V3_ENVIRONMENTS)


class MetaWorldEnv:
    """One MetaWorld task with action repeat, a fixed episode length and seeded resets."""

    def __init__(self, task: str, config: EnvConfig) -> None:
        from metaworld.env_dict import ALL_V3_ENVIRONMENTS_GOAL_HIDDEN, ALL_V3_ENVIRONMENTS_GOAL_OBSERVABLE

        if config.action_repeat < 1 or config.max_env_steps < 1:
            raise DcwmError("action_repeat and max_env_steps must be positive")
        if config.goal_observable:
            cls = ALL_V3_ENVIRONMENTS_GOAL_OBSERVABLE[f"{task}-goal-observable"]
        else:
            cls = ALL_V3_ENVIRONMENTS_GOAL_HIDDEN[f"{task}-goal-hidden"]
        self._env = cls(seed=0)
        self._env.max_path_length = max(self._env.max_path_length, config.max_env_steps)
        self._env._freeze_rand_vec = not config.randomize_each_reset
        self._env.seeded_rand_vec = True
        self.config = config
        self.task = task
        control_dt = float(self._env.model.opt.timestep) * self._env.frame_skip * config.action_repeat
        self._renderer = OffscreenRenderer(self._env.model, self._env.data, FLIPPED_CAMERAS)
        self.spec = EnvSpec(
            env_id=f"mw/{task}",
            suite="metaworld",
            task=task,
            obs_dim=int(self._env.observation_space.shape[0]),
            act_dim=int(self._env.action_space.shape[0]),
            episode_length=config.episode_length,
            action_repeat=config.action_repeat,
            control_freq=1.0 / control_dt,
            cameras=self._renderer.camera_names,
            has_success=True,
        )
        self._env_steps = 0

    @property
    def raw(self):
        """The underlying MetaWorld environment (scripted experts read its observations)."""
        return self._env

    def reset(self, seed: int) -> np.ndarray:
        self._env.seed(int(seed))
        obs, _ = self._env.reset()
        self._env_steps = 0
        return obs.astype(np.float32)

    def step(self, action: np.ndarray) -> StepResult:
        action = np.asarray(action, dtype=np.float32)
        if action.shape != (self.spec.act_dim,):
            raise DcwmError(f"action has shape {action.shape}, {self.spec.env_id} expects ({self.spec.act_dim},)")
        if not (-1.0 <= action.min() and action.max() <= 1.0):  # one cheap test on the hot path; NaN fails it too
            if not np.isfinite(action).all():
                raise DcwmError(f"non-finite action {action.tolist()} for {self.spec.env_id}")
            action = np.clip(action, -1.0, 1.0)
        if self._env_steps >= self.config.max_env_steps:
            raise DcwmError("episode is over: call reset() before step()")
        reward = 0.0
        info: dict = {}
        for _ in range(min(self.config.action_repeat, self.config.max_env_steps - self._env_steps)):
            obs, r, _, _, info = self._env.step(action)
            reward += float(r)
            self._env_steps += 1
        success = bool(info.get("success", 0.0))
        terminated = success and self.config.terminate_on_success
        truncated = (not terminated) and self._env_steps >= self.config.max_env_steps
        return StepResult(obs.astype(np.float32), reward, terminated, truncated, success)

    def render(self, camera: str = "corner2", size: int | tuple[int, int] = 128) -> np.ndarray:
        return self._renderer.render(camera, size)

    def close(self) -> None:
        self._renderer.close()
        self._env.close()
