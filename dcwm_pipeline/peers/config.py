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
        if not self.hidden_dims or any(int(h) < 1 for h in self.hidden_dims):
            raise DcwmError(f"hidden_dims must be a non-empty list of sizes ≥ 1, got {list(self.hidden_dims)}")


CONFIGS: dict[str, type] = {"rlpd": RLPDConfig}


def load_peer_config(name: str, overrides: dict[str, Any] | None = None) -> Any:
    """configs/peers/<name>.yaml with `overrides` on top, built and checked."""
    values = read_yaml(CONFIGS_DIR / "peers" / f"{name}.yaml")
    return build(CONFIGS[name], {**values, **(overrides or {})})


def to_plain(cfg: Any) -> dict[str, Any]:
    d = dataclasses.asdict(cfg)
    return {k: list(v) if isinstance(v, tuple) else v for k, v in d.items()}
