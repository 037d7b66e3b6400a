"""Decision-time planners, by name: each a `PlannerConfig` subclass (its settings) and a class built as
`cls(model, agent_config, act_dim, generator)` (the `Planner` protocol). The agent config nests the chosen
planner's settings (`AgentConfig.planner`); recipes and the CLI name a planner by its key here (`--set planner=…`).

To add one: a module here with its config and class, and one entry in PLANNERS (tests/test_planning.py registers
a toy random-shooting planner this way)."""

from __future__ import annotations

from dataclasses import dataclass, fields

from dcwm_pipeline.agent.planners.base import LatentModel, Planner, PlannerConfig, PlanRecord
from dcwm_pipeline.agent.planners.mppi import MPPIConfig, MPPIPlanner
from dcwm_pipeline.errors import DcwmError


@dataclass(frozen=True)
class PlannerEntry:
    config: type[PlannerConfig]
    planner: type


PLANNERS: dict[str, PlannerEntry] = {"mppi": PlannerEntry(MPPIConfig, MPPIPlanner)}
DEFAULT_PLANNER = "mppi"


def planner_entry(name: str) -> PlannerEntry:
    if name not in PLANNERS:
        raise DcwmError(f"unknown planner {name!r}; choose from {', '.join(PLANNERS)}")
    return PLANNERS[name]


def planner_keys(name: str | None = None) -> tuple[str, ...]:
    """The settings a user gives flat for planner `name` (every registered planner's when None)."""
    entries = [planner_entry(name)] if name is not None else list(PLANNERS.values())
    keys = [f.name for e in entries for f in fields(e.config) if f.name != "name"]
    return tuple(dict.fromkeys(keys))


__all__ = [
    "LatentModel",
    "MPPIConfig",
    "MPPIPlanner",
    "PLANNERS",
    "PlanRecord",
    "Planner",
    "PlannerConfig",
    "PlannerEntry",
    "planner_entry",
    "planner_keys",
    "DEFAULT_PLANNER",
]
