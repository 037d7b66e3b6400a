"""Collection policies: `random`, `scripted` (MetaWorld experts), each optionally noisy."""

from __future__ import annotations

from typing import Any

from dcwm_pipeline.envs.base import EnvSpec
from dcwm_pipeline.errors import DcwmError
from dcwm_pipeline.policies.base import Policy
from dcwm_pipeline.policies.random_policy import RandomPolicy
from dcwm_pipeline.policies.scripted import NoisyPolicy, ScriptedPolicy

POLICY_NAMES = ("random", "scripted")

__all__ = ["Policy", "RandomPolicy", "ScriptedPolicy", "NoisyPolicy", "make_policy", "policy_label", "POLICY_NAMES"]


def make_policy(name: str, spec: EnvSpec, noise: float = 0.0, epsilon: float = 0.0, seed: int = 0,
                planner: dict[str, Any] | None = None) -> Policy:
    """Build a collection policy by name for an environment; noise/epsilon wrap it when non-zero. `planner`: an
    agent's MPPI settings other than its checkpoint's (--plan)."""
    if planner and not name.startswith("agent:"):
        raise DcwmError("--plan sets how a trained agent plans; it needs --policy agent:<run or checkpoint>")
    if name.startswith("agent:"):
        policy: Policy = _agent_policy(name[len("agent:"):], spec, planner or {})
    elif name == "random":
        policy = RandomPolicy(spec.act_dim, seed)
    elif name == "scripted":
        if spec.suite != "metaworld":
            raise DcwmError(f"the scripted policy exists only for MetaWorld tasks, not {spec.env_id}; use --policy random")
        policy = ScriptedPolicy(spec.task)
    else:
        raise DcwmError(f"unknown policy {name!r}; choose one of: {', '.join(POLICY_NAMES)}, agent:<checkpoint>")
    if noise or epsilon:
        policy = NoisyPolicy(policy, spec.act_dim, noise=noise, epsilon=epsilon, seed=seed)
    return policy


def _agent_policy(path: str, spec: EnvSpec, planner: dict[str, Any]) -> Policy:
    """A trained DCWM agent (its last checkpoint) acting with MPPI."""
    from dcwm_pipeline.policies.agent_policy import AgentPolicy
    from dcwm_pipeline.training.checkpoint import load_agent, read_checkpoint_info

    info = read_checkpoint_info(path)
    if (info.obs_dim, info.act_dim) != (spec.obs_dim, spec.act_dim):
        raise DcwmError(f"checkpoint {path} has sizes (obs {info.obs_dim}, action {info.act_dim}) that do not fit {spec.env_id} "
                        f"(obs {spec.obs_dim}, action {spec.act_dim})")
    agent = load_agent(info.path, "cpu")
    if planner:
        agent.set_planner(**planner)
    return AgentPolicy(agent, "mppi", source=str(info.path))


def policy_label(name: str, noise: float = 0.0, epsilon: float = 0.0) -> str:
    """A short file-name-safe label, e.g. 'scripted', 'scripted-n0.1-e0.05', 'agent'."""
    label = "agent" if name.startswith("agent:") else name
    if noise:
        label += f"-n{noise:g}"
    if epsilon:
        label += f"-e{epsilon:g}"
    return label
