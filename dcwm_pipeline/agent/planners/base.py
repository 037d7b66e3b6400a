"""What every planner is: its settings (a `PlannerConfig`), what it needs of a model, what it returns, and a record
of one plan for inspection."""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, ClassVar, Protocol

from dcwm_pipeline.config import Settings

if TYPE_CHECKING:
    import torch


@dataclass(frozen=True)
class PlannerConfig(Settings):
    """The base of a planner's settings: `name` is the planner's name in the registry (agent.planners.PLANNERS).
    Its other fields are keys a user gives flat (`--set num_samples=64` while training, `--plan …` on a trained
    agent)."""

    KIND: ClassVar[str] = "a planner setting (--set on pretrain and finetune, --plan on collect and evaluate)"
    CHANNEL: ClassVar[str] = "--set"

    name: str = "mppi"


class LatentModel(Protocol):
    """What a planner needs of a model (the WorldModel, or an analytic toy model in tests)."""

    def encode(self, obs: torch.Tensor) -> torch.Tensor: ...
    def features(self, codes: torch.Tensor) -> torch.Tensor: ...
    def next_features(self, feat: torch.Tensor, action: torch.Tensor) -> torch.Tensor: ...
    def planning_model(self, precision: str) -> LatentModel: ...
    def predict_reward(self, feat: torch.Tensor, action: torch.Tensor, next_feat: torch.Tensor) -> torch.Tensor: ...
    def q(self, feat: torch.Tensor, action: torch.Tensor, heads: torch.Tensor | None = None) -> torch.Tensor: ...
    def pi(self, feat: torch.Tensor) -> torch.Tensor: ...
    def prior_action(self, obs: torch.Tensor, feat: torch.Tensor) -> torch.Tensor: ...


@dataclass(frozen=True)
class PlanRecord:
    """What one plan saw, for inspection (`Planner.plan(…, record=True)`): first-step actions and the last
    iteration's elites. A planner without elites fills what it has (its best candidates)."""

    chosen: torch.Tensor  # [E, A] the action returned (after exploration noise)
    prior: torch.Tensor | None  # [E, A] the prior policy's first action (None without prior trajectories)
    elite_mean: torch.Tensor  # [E, A] the elites' score-weighted mean first action
    elite_std: torch.Tensor  # [E, A] the elites' score-weighted spread of the first action
    elite_returns: torch.Tensor  # [E, K] J of each elite, best first
    trust_low: torch.Tensor | None  # [E, A] the trust region's box on the first action (None: unconstrained)
    trust_high: torch.Tensor | None


class Planner(Protocol):
    """A decision-time planner over a latent model. Built as `cls(model, agent_config, act_dim, generator)`: it reads
    its own settings from `agent_config.planner` (and agent settings it shares, e.g. `num_q`, `policy_noise`)."""

    generator: torch.Generator

    def reset(self) -> None:
        """Forget any warm start (every episode start)."""

    def seed_environments(self, seeds: list[int] | None) -> None:
        """One random stream per environment of the coming batched plans (None: the planner's generator for all)."""

    def plan(
        self, obs: torch.Tensor, explore_std: float = 0.0, *, trust_radius: float | None = None, record: bool = False
    ) -> tuple[torch.Tensor, PlanRecord | None]:
        """obs [E, obs_dim] → first actions [E, A] in [-1, 1] (+ `explore_std` noise), and the plan's record when
        `record`. `trust_radius` overrides the configured one for this plan (an online schedule)."""
