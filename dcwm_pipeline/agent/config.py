"""The agent's hyperparameters: one frozen dataclass with its planner's settings nested, presets in
`configs/agent/<preset>.yaml`, recipes in `configs/recipe/<name>.yaml` (both flat: a planner key is given beside
the others and lands in `AgentConfig.planner`)."""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any, ClassVar

from dcwm_pipeline.agent.planners import DEFAULT_PLANNER, PLANNERS, PlannerConfig, planner_entry, planner_keys
from dcwm_pipeline.config import BIG, Settings, build, config_file, load_recipe, read_yaml, setting
from dcwm_pipeline.envs.base import EnvConfig
from dcwm_pipeline.errors import DcwmError
from dcwm_pipeline.settings import FinetuneConfig, PretrainConfig

ENCODINGS = ("codebook", "onehot", "label")
DYNAMICS = ("stochastic", "deterministic")
CONSISTENCY = ("ce", "mse")


def _default_planner() -> PlannerConfig:
    return planner_entry(DEFAULT_PLANNER).config()


@dataclass(frozen=True)
class AgentConfig(Settings):
    """World model, critic, actor and planner settings. Defaults are the published (`paper`) values."""

    KIND: ClassVar[str] = (
        "an agent setting (--set on pretrain and finetune, a preset or recipe; a planner key also --plan on collect "
        "and evaluate)"
    )
    CHANNEL: ClassVar[str] = "--set"

    preset: str = setting("paper", help="The size preset (configs/agent/) these values started from.")
    recipe: str = setting("paper", help="The algorithm recipe (configs/recipe/) applied on top of the preset.")
    # world model
    latent_dim: int = setting(512, low=1, high=16384, help="d: the latent's positions, each one FSQ code.")
    fsq_levels: tuple[int, ...] = setting(
        (5, 3), help=("FSQ levels: b = len(levels) channels per position, |C| = prod(levels) codes per position.")
    )
    enc_dim: int = setting(256, low=1, high=16384, help="The encoder's hidden width.")
    mlp_dim: int = setting(512, low=1, high=16384, help="The hidden width of the dynamics, reward, critic and actors.")
    num_q: int = setting(5, low=2, high=64, help="Critic heads (≥ 2: targets use the min of two of them).")
    horizon: int = setting(5, low=1, high=1000, help="Latent rollout length in the world-model loss.")
    rho: float = setting(0.9, low=0, high=1, low_open=True, help="Per-step weight of the rollout loss.")
    consistency_coef: float = setting(1.0, low=0, high=1e6, help="Weight of the next-code (consistency) loss.")
    reward_coef: float = setting(1.0, low=0, high=1e6, help="Weight of the reward loss.")
    gumbel_tau: float = setting(1.0, low=0, high=1e3, low_open=True, help="Gumbel-softmax temperature of the dynamics.")
    reward_input: str = setting(
        "code_action",
        choices=("code_action", "next_code"),
        help=(
            "What the reward head reads: code_action, R(c, a) as published, or next_code, R(ĉ') of the predicted next "
            "code."
        ),
    )
    reward_scale: float = setting(
        1.0, low=0, high=1e6, low_open=True, help=("Rewards (and so Q) are multiplied by this inside the agent.")
    )
    obs_norm: bool = setting(
        False,
        help=(
            "false: observations enter the encoder raw, as in the reference. true standardises them with the "
            "statistics of the first data (std floored at 1e-3): dimensions that never move in that data (object "
            "height, quaternion) then jump by tens of σ at the first contact and scramble the codes."
        ),
    )
    # ablations
    encoding: str = setting(
        "codebook", choices=ENCODINGS, help=("Ablation: how a code is fed on: codebook (published), onehot or label.")
    )
    dynamics: str = setting(
        "stochastic",
        choices=DYNAMICS,
        help=("stochastic (Gumbel-softmax samples, published) or deterministic (the expected code)."),
    )
    consistency: str = setting(
        "ce", choices=CONSISTENCY, help=("ce (cross-entropy on code indices, published) or mse (on the codes).")
    )
    # critic and prior policy (TD3 style)
    gamma: float = setting(0.99, low=0, high=1, low_open=True, help="The critic's discount.")
    n_step: int = setting(3, low=1, high=1000, help="Steps of the critic's n-step targets.")
    tau: float = setting(0.005, low=0, high=1, low_open=True, help="Polyak rate of the target critic.")
    policy_noise: float = setting(
        0.2, low=0, high=100, help=("TD3's target-policy noise σ (and the planner's policy trajectories').")
    )
    noise_clip: float = setting(0.3, low=0, high=100, help="TD3's clip of that noise.")
    actor_update_freq: int = setting(2, low=1, high=10**6, help="Critic updates per actor update (TD3's delay).")
    bc_alpha: float = setting(0.0, low=0, high=1e6, help="TD3+BC's α; 0 turns the behaviour-cloning term off.")
    bc_return_temperature: float = setting(
        0.0,
        low=0,
        high=1e6,
        help=(
            "Return-weighted actor loss: each transition's TD3+BC loss weighs exp((R / R_best − 1) / temperature), R "
            "its episode's return and R_best the best episode's in the replay (weights rescaled to mean 1 in each "
            "batch), so a prior policy learned from mixed-quality logs copies their best episodes, not the average of "
            "all. 0: every transition weighs the same (published; also when no episode's return is above 0)."
        ),
    )
    prior_input: str = setting(
        "latent",
        choices=("latent", "obs"),
        help=(
            "What the prior policy reads when it acts and proposes the planner's first action: latent (published) its "
            "codes; obs the observation itself, through a second actor head trained by the same TD3+BC loss (the "
            "codes still drive the later plan steps). Offline, the codes lose the gripper-object geometry precise "
            "actions need."
        ),
    )
    prior_average: float = setting(
        0.0,
        low=0,
        high=0.9999,
        help=(
            "> 0: acting reads a running average of the prior policy's weights (this decay per actor step), while the "
            "updates train the live ones. On a fixed buffer the live prior's success jumps between updates "
            "(pick-place: 93 %, 53 %, 3 %, 93 % at 500, 1,000, 1,500, 2,000) and the average's holds (80–90 %); "
            "fine-tuned online with 0.998 it did not end higher (pick-place 40 % against 60 %, coffee-pull 80 % / 70 "
            "% against 80 % / 80 %), so it is off by default. 0: act with the latest weights (published)."
        ),
    )
    bc_encoder_coef: float = setting(
        0.0,
        low=0,
        high=1e6,
        help=(
            "Weight of a behaviour-cloning loss through the encoder, in the world-model loss: the codes then keep "
            "what the data's actions depend on (gripper-object geometry), which dynamics and reward alone leave "
            "coarse."
        ),
    )
    # optimisation
    lr_wm: float = setting(1e-4, low=0, high=1, low_open=True, help="Learning rate of the world model.")
    lr_ac: float = setting(3e-4, low=0, high=1, low_open=True, help="Learning rate of the critic and the actor.")
    grad_clip: float = setting(20.0, low=0, high=1e9, low_open=True, help="Gradient-norm clip.")
    batch_size: int = setting(512, low=1, high=65536, help="Slices per update.")
    planner: PlannerConfig = setting(
        factory=_default_planner,
        help=("The planner and its settings (agent.planners: mppi, DC-MPC's MPPI on expected codes), given flat."),
    )
    plan: bool = setting(
        True,
        help=(
            "How the agent acts when no one says otherwise: true plans with its planner (published), false acts with "
            "its prior policy alone. `finetune --act` sets it for the agent it fine-tunes (so `evaluate` and `collect "
            "--policy agent:` act as it was fine-tuned); `evaluate --mode` overrides it for one evaluation."
        ),
    )
    trust_radius_end: float | None = setting(
        None,
        low=0,
        high=100,
        low_open=True,
        help=(
            "Online, MPPI's trust region widens linearly from mppi_trust_radius to this over explore_episodes planned "
            "episodes, as the model learns the states the agent itself visits. null: the radius stays fixed."
        ),
    )
    # exploration during online training
    explore_start: float = setting(
        1.0, low=0, high=100, help="Online exploration noise σ at the first planned episode."
    )
    explore_end: float = setting(0.05, low=0, high=100, help="…and after explore_episodes planned episodes.")
    explore_episodes: int = setting(250, low=0, high=BIG, help="Planned episodes over which σ decays linearly.")

    def __post_init__(self) -> None:
        radius = getattr(self.planner, "mppi_trust_radius", None)
        checks = [
            (isinstance(self.planner, PlannerConfig), "planner must be a planner's settings"),
            (
                self.trust_radius_end is None or (radius is not None and self.trust_radius_end > 0),
                "trust_radius_end needs mppi_trust_radius and must be > 0",
            ),
            (all(level >= 2 for level in self.fsq_levels) and self.fsq_levels, "fsq_levels must be integers ≥ 2"),
        ]
        for ok, message in checks:
            if not ok:
                raise DcwmError(f"agent config: {message}")
        super().__post_init__()  # every number in its range, every choice one of its choices (config.check_values)
        if len(self.fsq_levels) > 16 or max(self.fsq_levels) > 1024 or self.num_codes > 65536:
            raise DcwmError(
                f"agent config: fsq_levels {list(self.fsq_levels)} must be at most 16 levels of ≤ 1024, ≤ 65536 codes "
                "in all"
            )
        # What the sizes cost before anything is allocated: the code layer's weights, and one batch of codes.
        codes = self.latent_dim * self.num_codes
        if codes * self.mlp_dim > 2**31 or self.batch_size * (self.horizon + 1) * codes > 2**32:
            raise DcwmError(
                f"agent config: latent_dim {self.latent_dim} × {self.num_codes} codes with mlp_dim {self.mlp_dim} and "
                f"batch_size {self.batch_size} needs more than 8 GiB for one layer or 16 GiB for one batch"
            )

    @property
    def code_channels(self) -> int:
        return len(self.fsq_levels)

    @property
    def num_codes(self) -> int:
        return math.prod(self.fsq_levels)


def _fields(config: Any) -> dict[str, Any]:
    return {f.name: getattr(config, f.name) for f in dataclasses.fields(config)}


def _planner(name: str, values: dict[str, Any]) -> PlannerConfig:
    entry = planner_entry(name)
    return build(entry.config, {**values, "name": name}, (AgentConfig,))


def agent_config(values: dict[str, Any]) -> AgentConfig:
    """An AgentConfig from a mapping as users, presets, recipes and checkpoints write it: planner keys flat beside the
    others (every checkpoint before the nested planner) and/or nested under `planner` (a mapping with its `name`, or
    just a planner's name). Unknown keys are one line naming where they belong."""
    values = dict(values)
    nested = values.pop("planner", None)
    if isinstance(nested, str) or nested is None:
        nested = {"name": nested or DEFAULT_PLANNER}
    if isinstance(nested, PlannerConfig):
        nested = _fields(nested)
    if not isinstance(nested, dict):
        raise DcwmError(f"agent config: planner must be a planner's name or a mapping of its settings, got {nested!r}")
    name = str(nested.get("name", DEFAULT_PLANNER))
    keys = set(planner_keys(name))
    flat = {k: values.pop(k) for k in list(values) if k in keys}
    planner = _planner(name, {**nested, **flat})
    others = (EnvConfig, PretrainConfig, FinetuneConfig)
    return build(AgentConfig, {**values, "planner": planner}, others)


def load_agent_config(preset: str, overrides: dict[str, Any] | None = None, recipe: str | None = None) -> AgentConfig:
    """Values in precedence order: AgentConfig defaults < preset (configs/agent/) < recipe (configs/recipe/) <
    overrides.

    `recipe` None keeps the recipe named in `overrides` (a checkpoint's config) and applies no recipe file.
    """
    values = read_yaml(config_file("preset", preset))
    if recipe is not None:
        values.update(load_recipe(recipe).agent)
        values["recipe"] = recipe
    given = _flatten(overrides or {})
    name = given.get("planner", values.get("planner", DEFAULT_PLANNER))
    if isinstance(name, str) and name in PLANNERS:  # presets and recipes give the default planner's keys: not another's
        foreign = set(planner_keys()) - set(planner_keys(name))
        values = {k: v for k, v in values.items() if k not in foreign}
    values.update(given)
    values["preset"] = preset
    return agent_config(values)


def _flatten(values: dict[str, Any]) -> dict[str, Any]:
    """A nested `planner` mapping (a checkpoint's to_dict) as flat keys, so it merges key by key with a preset's;
    flat planner keys beside it (`--set` over a checkpoint's config) win."""
    nested = values.get("planner")
    if not isinstance(nested, dict):
        return values
    # a flat key beside the mapping is the later word
    return {
        **{k: v for k, v in nested.items() if k != "name"},
        **{k: v for k, v in values.items() if k != "planner"},
        "planner": nested.get("name", DEFAULT_PLANNER),
    }
