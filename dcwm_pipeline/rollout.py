"""Run one episode of a policy in an environment into a canonical Episode (collection and evaluation share it)."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from dcwm_pipeline.data.episode import Episode
from dcwm_pipeline.envs.base import Env
from dcwm_pipeline.policies.base import Policy


def rollout(env: Env, policy: Policy, seed: int, cameras: Sequence[str] = (), image_size: int = 128) -> Episode:
    """One seeded episode; arrays are preallocated so the loop costs little beyond env and policy."""
    spec = env.spec
    T = spec.episode_length
    obs = np.empty((T + 1, spec.obs_dim), dtype=np.float32)
    actions = np.empty((T, spec.act_dim), dtype=np.float32)
    rewards = np.empty(T, dtype=np.float32)
    terminations = np.zeros(T, dtype=bool)
    truncations = np.zeros(T, dtype=bool)
    success = np.zeros(T, dtype=bool)
    frames = {cam: np.empty((T + 1, image_size, image_size, 3), dtype=np.uint8) for cam in cameras}

    policy.reset(seed)
    obs[0] = env.reset(seed)
    for cam in cameras:
        frames[cam][0] = env.render(cam, image_size)
    t = 0
    for t in range(T):
        action = policy.act(obs[t])
        actions[t] = action
        step = env.step(action)
        obs[t + 1] = step.observation
        rewards[t] = step.reward
        terminations[t] = step.terminated
        truncations[t] = step.truncated
        success[t] = step.success
        for cam in cameras:
            frames[cam][t + 1] = env.render(cam, image_size)
        if step.terminated or step.truncated:
            break
    n = t + 1
    if not (terminations[t] or truncations[t]):  # env length shorter than the spec said: mark the cut
        truncations[t] = True
    return Episode(
        observations=obs[: n + 1], actions=actions[:n], rewards=rewards[:n], terminations=terminations[:n],
        truncations=truncations[:n], success=success[:n], images={c: f[: n + 1] for c, f in frames.items()},
        info={"seed": int(seed), **policy.describe()},
    )
