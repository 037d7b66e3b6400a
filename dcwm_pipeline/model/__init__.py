"""The DCWM model: FSQ codes, categorical dynamics, reward, critic ensemble and prior policy."""

from dcwm_pipeline.model.config import AgentConfig, load_agent_config
from dcwm_pipeline.model.fsq import FSQ
from dcwm_pipeline.model.world_model import WorldModel

__all__ = ["AgentConfig", "load_agent_config", "FSQ", "WorldModel"]
