"""What an agent is: its config (with its planner's settings nested), its world model, its planners, acting,
learning, and its save format.

    from dcwm_pipeline.agent import DCWMAgent
    agent = DCWMAgent.load("runs/quickstart/finetune")    # a run folder, a checkpoint folder or hf://USER/NAME
    action = agent.act(observation)                       # its own way (config `plan`: plans with its planner)
    prior = agent.act(observation, mode="policy")         # the prior policy alone
"""

from dcwm_pipeline.agent.agent import (
    DCWMAgent,
    act_modes,
    load_agent,
    load_checkpoint,
    own_mode,
    resolve_device,
)
from dcwm_pipeline.agent.config import AgentConfig, agent_config, load_agent_config

__all__ = [
    "DCWMAgent",
    "load_agent",
    "load_checkpoint",
    "AgentConfig",
    "agent_config",
    "load_agent_config",
    "act_modes",
    "own_mode",
    "resolve_device",
]
