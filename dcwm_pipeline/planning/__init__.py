"""Decision-time planning."""

from dcwm_pipeline.planning.mppi import MPPIPlanner

__all__ = ["MPPIPlanner"]
