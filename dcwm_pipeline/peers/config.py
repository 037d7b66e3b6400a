"""Each peer's settings: one frozen dataclass per peer, its values in configs/peers/<peer>.yaml (the one source,
with the published source of each value cited there); a sweep's `finetune.overrides` go on top."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any, ClassVar

from dcwm_pipeline.config import CONFIGS_DIR, Settings, build, read_yaml, setting
from dcwm_pipeline.errors import DcwmError


@dataclass(frozen=True)
class RLPDConfig(Settings):
    """SAC in RLPD's recipe. No defaults here: configs/peers/rlpd.yaml holds every value and its source.

    The update-to-data ratio is not here: it is the finetune stage's `updates_per_step` (dcwm's own ratio by
    default; the `rlpd-utd20` arm runs the published one), as the offline share of a batch is its `offline_ratio`."""

    KIND: ClassVar[str] = "an RLPD setting (configs/peers/rlpd.yaml; in a sweep: finetune.overrides)"
    CHANNEL: ClassVar[str] = "--set"

    hidden_dims: tuple[int, ...]  # actor and each critic
    n_critics: int = setting(low=1, high=100)  # the critic ensemble
    n_min_critics: int = setting(low=1, high=100)  # the target: min over a random subset of this many (REDQ)
    critic_layer_norm: bool
    learning_rate: float = setting(low=0, high=1, low_open=True)  # actor, critics and temperature
    batch_size: int = setting(low=1, high=100_000)
    gamma: float = setting(low=0, high=1)
    tau: float = setting(low=0, high=1, low_open=True)
    init_temperature: float = setting(low=0, high=1000, low_open=True)
    target_entropy_per_action_dim: float = setting(low=-100, high=100)  # target entropy = this × action size
    learning_starts: int = setting(low=0, high=10**9)  # online env steps before the first update
    published_updates_per_step: int = setting(low=1, high=1000)  # stated, for the report and the -utd arm: not run

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.n_min_critics > self.n_critics:
            raise DcwmError(f"n_min_critics ({self.n_min_critics}) cannot exceed n_critics ({self.n_critics})")
        _check_sizes("hidden_dims", self.hidden_dims)


def _check_sizes(key: str, sizes: tuple[int, ...]) -> None:
    if not sizes or any(int(h) < 1 for h in sizes):
        raise DcwmError(f"{key} must be a non-empty list of sizes ≥ 1, got {list(sizes)}")


@dataclass(frozen=True)
class D3rlpyPeerConfig(Settings):
    """What IQL and Cal-QL on d3rlpy share: offline pretraining on the collect stage's files for `offline_steps`
    gradient steps, then online fine-tuning with the offline data kept (`mixed_batches`: each batch the finetune
    stage's `offline_ratio` offline, d3rlpy's MixedReplayBuffer; otherwise the offline episodes seed the online FIFO
    buffer and are sampled uniformly with it). The online update-to-data ratio is the finetune stage's
    `updates_per_step`; the published one is stated in `published_updates_per_step`."""

    CHANNEL: ClassVar[str] = "--set"

    offline_steps: int = setting(low=0, high=10**8)
    mixed_batches: bool
    actor_hidden_dims: tuple[int, ...]
    critic_hidden_dims: tuple[int, ...]  # each critic (and IQL's value function)
    n_critics: int = setting(low=1, high=100)
    actor_learning_rate: float = setting(low=0, high=1, low_open=True)
    critic_learning_rate: float = setting(low=0, high=1, low_open=True)
    batch_size: int = setting(low=1, high=100_000)
    gamma: float = setting(low=0, high=1)
    tau: float = setting(low=0, high=1, low_open=True)
    published_updates_per_step: int = setting(low=1, high=1000)  # stated, for the report: not run

    def __post_init__(self) -> None:
        super().__post_init__()
        _check_sizes("actor_hidden_dims", self.actor_hidden_dims)
        _check_sizes("critic_hidden_dims", self.critic_hidden_dims)


@dataclass(frozen=True)
class IQLConfig(D3rlpyPeerConfig):
    """IQL (d3rlpy's IQLConfig). No defaults here: configs/peers/iql.yaml holds every value and its source."""

    KIND: ClassVar[str] = "an IQL setting (configs/peers/iql.yaml; in a sweep: finetune.overrides)"

    expectile: float = setting(low=0, high=1, low_open=True)  # τ of the value function's expectile regression
    weight_temp: float = setting(low=0, high=1000)  # β, the inverse temperature of the advantage weights
    max_weight: float = setting(low=0, high=10**6, low_open=True)  # advantage weights clipped here
    actor_cosine_decay: bool  # the actor's learning rate decays to 0 over the offline steps, reset for online


@dataclass(frozen=True)
class CalQLConfig(D3rlpyPeerConfig):
    """Cal-QL (d3rlpy's CalQLConfig: CQL with its Q-values of policy actions kept above the data's Monte-Carlo
    returns). No defaults here: configs/peers/calql.yaml holds every value and its source."""

    KIND: ClassVar[str] = "a Cal-QL setting (configs/peers/calql.yaml; in a sweep: finetune.overrides)"

    temp_learning_rate: float = setting(low=0, high=1, low_open=True)  # SAC's entropy temperature
    alpha_learning_rate: float = setting(low=0, high=1)  # the conservative weight's Lagrangian; 0: α fixed
    initial_temperature: float = setting(low=0, high=1000, low_open=True)
    initial_alpha: float = setting(low=0, high=1000, low_open=True)
    alpha_threshold: float = setting(low=-1000, high=1000)  # the Lagrangian's target gap τ
    conservative_weight: float = setting(low=0, high=1000)
    n_action_samples: int = setting(low=1, high=1000)
    max_q_backup: bool


CONFIGS: dict[str, type] = {"rlpd": RLPDConfig, "iql": IQLConfig, "calql": CalQLConfig}


def load_peer_config(name: str, overrides: dict[str, Any] | None = None) -> Any:
    """configs/peers/<name>.yaml with `overrides` on top, built and checked."""
    values = read_yaml(CONFIGS_DIR / "peers" / f"{name}.yaml")
    return build(CONFIGS[name], {**values, **(overrides or {})})


def to_plain(cfg: Any) -> dict[str, Any]:
    d = dataclasses.asdict(cfg)
    return {k: list(v) if isinstance(v, tuple) else v for k, v in d.items()}
