"""The DCWM world model: FSQ codes, categorical dynamics, reward, critic ensemble and prior policy."""

from dcwm_pipeline.agent.model.fsq import FSQ
from dcwm_pipeline.agent.model.world_model import WorldModel

__all__ = ["FSQ", "WorldModel"]
