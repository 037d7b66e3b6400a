"""Collection policies: `random`, `scripted` (MetaWorld experts), each optionally noisy."""

from __future__ import annotations

from dcwm_pipeline.envs.base import EnvSpec
from dcwm_pipeline.errors import DcwmError
from dcwm_pipeline.policies.base import Policy
from dcwm_pipeline.policies.random_policy import RandomPolicy
from dcwm_pipeline.policies.scripted import NoisyPolicy, ScriptedPolicy

POLICY_NAMES = ("random", "scripted")

__all__ = [
    "Policy",
    "RandomPolicy",
    "ScriptedPolicy",
    "NoisyPolicy",
    "make_policy",
    "with_noise",
    "policy_label",
    "POLICY_NAMES",
]


def make_policy(name: str, spec: EnvSpec, noise: float = 0.0, epsilon: float = 0.0, seed: int = 0) -> Policy:
    """Build a collection policy by name for an environment; noise/epsilon wrap it when non-zero. A trained agent
    (`agent:<run>`) is the agent's own policy (agent.policy.agent_policy), wrapped the same way (`with_noise`)."""
    if name == "random":
        policy: Policy = RandomPolicy(spec.act_dim, seed)
    elif name == "scripted":
        if spec.suite != "metaworld":
            raise DcwmError(
                f"the scripted policy exists only for MetaWorld tasks, not {spec.env_id}; use --policy random"
            )
        policy = ScriptedPolicy(spec.task)
    else:
        raise DcwmError(f"unknown policy {name!r}; choose one of: {', '.join(POLICY_NAMES)}, agent:<checkpoint>")
    return with_noise(policy, spec, noise, epsilon, seed)


def with_noise(policy: Policy, spec: EnvSpec, noise: float = 0.0, epsilon: float = 0.0, seed: int = 0) -> Policy:
    """`policy` with Gaussian noise σ `noise` and a random action with probability `epsilon` (unchanged when both 0)."""
    if noise or epsilon:
        return NoisyPolicy(policy, spec.act_dim, noise=noise, epsilon=epsilon, seed=seed)
    return policy


def policy_label(name: str, noise: float = 0.0, epsilon: float = 0.0) -> str:
    """A short file-name-safe label, e.g. 'scripted', 'scripted-n0.1-e0.05', 'agent'."""
    label = "agent" if name.startswith("agent:") else name
    if noise:
        label += f"-n{noise:g}"
    if epsilon:
        label += f"-e{epsilon:g}"
    return label
