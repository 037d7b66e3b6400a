"""MetaWorld's hand-written expert policies (`metaworld.policies`), optionally made noisy for diverse data."""

from __future__ import annotations

import warnings
from typing import Any

import numpy as np

from dcwm_pipeline.errors import DcwmError


class ScriptedPolicy:
    """The MetaWorld expert for one task; needs the goal-observable 39-d observation."""

    name = "scripted"

    def __init__(self, task: str) -> None:
        from metaworld.policies import ENV_POLICY_MAP

        if task not in ENV_POLICY_MAP:
            raise DcwmError(f"no scripted expert for MetaWorld task {task!r}")
        self.task = task
        self._expert = ENV_POLICY_MAP[task]()

    def reset(self, seed: int) -> None:
        """Experts are deterministic functions of the observation."""

    def act(self, observation: np.ndarray) -> np.ndarray:
        with warnings.catch_warnings():  # "Constant(s) may be too high": the clip below is the answer to it
            warnings.filterwarnings("ignore", message="Constant", category=UserWarning)
            action = self._expert.get_action(np.asarray(observation, dtype=np.float64))
        return np.clip(action, -1.0, 1.0).astype(np.float32)

    def describe(self) -> dict[str, Any]:
        return {"policy": self.name, "expert": type(self._expert).__name__}


class NoisyPolicy:
    """Wraps a policy with Gaussian action noise (σ) and ε-random actions, then clips to [-1, 1].

    The two knobs give the two kinds of diversity offline RL datasets use: small perturbations around
    the expert's path (σ) and occasional off-path actions that show what failure looks like (ε).
    """

    def __init__(self, inner: Any, act_dim: int, noise: float = 0.0, epsilon: float = 0.0, seed: int = 0) -> None:
        if noise < 0:
            raise DcwmError(f"--noise must be ≥ 0, got {noise}")
        if not 0.0 <= epsilon <= 1.0:
            raise DcwmError(f"--epsilon must be in [0, 1], got {epsilon}")
        self.inner = inner
        self.act_dim = act_dim
        self.noise = noise
        self.epsilon = epsilon
        self.name = inner.name
        self._rng = np.random.default_rng(seed)

    def reset(self, seed: int) -> None:
        self.inner.reset(seed)
        self._rng = np.random.default_rng([seed, 1])  # a stream independent of the inner policy's

    def act(self, observation: np.ndarray) -> np.ndarray:
        action = self.inner.act(observation)
        if self.epsilon > 0 and self._rng.random() < self.epsilon:
            return self._rng.uniform(-1.0, 1.0, self.act_dim).astype(np.float32)
        if self.noise > 0:
            action = action + self._rng.normal(0.0, self.noise, self.act_dim)
        return np.clip(action, -1.0, 1.0).astype(np.float32)

    def describe(self) -> dict[str, Any]:
        return {**self.inner.describe(), "noise": self.noise, "epsilon": self.epsilon}
