"""The agent's hyperparameters: one frozen dataclass, presets in `configs/agent/<preset>.yaml`."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

from dcwm_pipeline.config import build, check_values, config_file, load_recipe, read_yaml
from dcwm_pipeline.errors import DcwmError

ENCODINGS = ("codebook", "onehot", "label")
DYNAMICS = ("stochastic", "deterministic")
CONSISTENCY = ("ce", "mse")
# Settings that only change how the agent plans, so they may differ from the ones it was trained with.
PLANNER_KEYS = ("mppi_horizon", "iterations", "num_samples", "num_pi_trajs", "num_elites", "min_std", "max_std",
                "temperature", "plan_discount", "mppi_action", "mppi_mean_init", "mppi_init_std", "mppi_trust_radius",
                "plan_precision")


@dataclass(frozen=True)
class AgentConfig:
    """World model, critic, actor and planner settings. Defaults are the published (`paper`) values."""

    preset: str = "paper"  # the size preset (configs/agent/) these values started from
    recipe: str = "paper"  # the algorithm recipe (configs/recipe/) applied on top of it
    # world model
    latent_dim: int = 512  # d: latent positions
    fsq_levels: tuple[int, ...] = (5, 3)  # b = len(levels) channels, |C| = prod(levels) codes per position
    enc_dim: int = 256
    mlp_dim: int = 512
    num_q: int = 5
    horizon: int = 5  # latent rollout length in the world-model loss
    rho: float = 0.9  # per-step weight of the rollout loss
    consistency_coef: float = 1.0
    reward_coef: float = 1.0
    gumbel_tau: float = 1.0
    reward_input: str = "code_action"  # code_action: R(c, a) as published | next_code: R(ĉ') of the predicted next code
    reward_scale: float = 1.0  # rewards (and so Q) are multiplied by this inside the agent
    # Observations enter the encoder raw, as in the reference. `true` standardises them with the statistics of
    # the first data (std floored at 1e-3): dimensions that never move in that data (object height,
    # quaternion) then jump by tens of σ at the first contact and scramble the codes.
    obs_norm: bool = False
    # ablations
    encoding: str = "codebook"  # codebook | onehot | label
    dynamics: str = "stochastic"  # stochastic (Gumbel-softmax samples) | deterministic (expected code)
    consistency: str = "ce"  # ce (cross-entropy on code indices) | mse (on codes)
    # critic and prior policy (TD3 style)
    gamma: float = 0.99
    n_step: int = 3
    tau: float = 0.005
    policy_noise: float = 0.2
    noise_clip: float = 0.3
    actor_update_freq: int = 2
    bc_alpha: float = 0.0  # TD3+BC: 0 turns the behaviour-cloning term off
    # What the prior policy reads when it acts and proposes the planner's first action: `latent` (published) its
    # codes; `obs` the observation itself, through a second actor head trained by the same TD3+BC loss (the codes
    # still drive the later plan steps). Offline, the codes lose the gripper-object geometry precise actions need.
    prior_input: str = "latent"
    # Weight of a behaviour-cloning loss through the encoder, in the world-model loss: the codes then keep what
    # the data's actions depend on (gripper-object geometry), which dynamics and reward alone leave coarse.
    bc_encoder_coef: float = 0.0
    # optimisation
    lr_wm: float = 1e-4
    lr_ac: float = 3e-4
    grad_clip: float = 20.0
    batch_size: int = 512
    # MPPI
    mppi_horizon: int = 3
    iterations: int = 6
    num_samples: int = 512
    num_pi_trajs: int = 24
    num_elites: int = 64
    min_std: float = 0.05
    max_std: float = 2.0
    temperature: float = 0.5
    # The planner discounts rewards and the terminal value with ρ (the reference's `_single_estimate_value`),
    # not with the critic's γ: at horizon 3 the terminal Q weighs 0.73, not 0.97.
    plan_discount: float = 0.9
    # The action taken: "sample" (an elite drawn by its score, as published: use_mppi_mean False) or "mean"
    # (the score-weighted mean of the elites, which no elite may have proposed).
    mppi_action: str = "sample"
    # Where each plan starts: "shift" (the previous plan shifted one step; zeros at an episode start, as
    # published) or "policy" (the prior policy's trajectory, searched within mppi_init_std of it). A model
    # learned from narrow offline data cannot rank actions far from that data, so planning from it
    # needs the second; None for mppi_init_std means max_std.
    mppi_mean_init: str = "shift"
    mppi_init_std: float | None = None
    # A trust region: every sampled action stays within this distance (per dimension) of the prior policy's
    # trajectory, so the planner only ranks actions the data supports (offline, cf. MBOP and LOOP's ARC).
    # None: unconstrained, as published. Refits are convex combinations of samples, so they stay inside too.
    mppi_trust_radius: float | None = None
    # The matmuls of every head a plan runs: "float32"; "bfloat16" (3–4x the fp32 GEMM rate on a CPU with AMX, and on
    # recent GPUs; a `paper` plan in half the time), or "auto": bfloat16 where the device multiplies it natively and the
    # model is large enough for it to pay (`WorldModel.bf16_plans_faster`: `paper`, not `small`). float32 by default:
    # bf16 ranks candidates almost alike but not alike enough to hold a reached goal (reach, one checkpoint, 20 unseen
    # seeds: success_final 100 % in fp32, 40 % in bf16; benchmarks/README.md). Training is always float32.
    plan_precision: str = "float32"
    # Online, the trust region widens linearly from mppi_trust_radius to this over `explore_episodes` planned
    # episodes, as the model learns the states the agent itself visits. None: the radius stays fixed.
    trust_radius_end: float | None = None
    # exploration during online training: std decays linearly over `explore_episodes` episodes
    explore_start: float = 1.0
    explore_end: float = 0.05
    explore_episodes: int = 250

    def __post_init__(self) -> None:
        checks = [
            (self.encoding in ENCODINGS, f"encoding must be one of {ENCODINGS}"),
            (self.dynamics in DYNAMICS, f"dynamics must be one of {DYNAMICS}"),
            (self.consistency in CONSISTENCY, f"consistency must be one of {CONSISTENCY}"),
            (self.reward_input in ("code_action", "next_code"), "reward_input must be code_action or next_code"),
            (self.mppi_mean_init in ("shift", "policy"), "mppi_mean_init must be shift or policy"),
            (self.mppi_action in ("sample", "mean"), "mppi_action must be sample or mean"),
            (self.plan_precision in ("auto", "float32", "bfloat16"), "plan_precision must be auto, float32 or bfloat16"),
            (self.prior_input in ("latent", "obs"), "prior_input must be latent or obs"),
            (0.0 < self.plan_discount <= 1.0 and 0.0 < self.gamma <= 1.0, "gamma and plan_discount must be in (0, 1]"),
            (self.num_pi_trajs >= 1 or (self.mppi_mean_init == "shift" and self.mppi_trust_radius is None),
             "mppi_mean_init=policy and mppi_trust_radius need num_pi_trajs ≥ 1"),
            (self.mppi_trust_radius is None or self.mppi_trust_radius > 0, "mppi_trust_radius must be > 0 (or null)"),
            (self.trust_radius_end is None or (self.mppi_trust_radius is not None and self.trust_radius_end > 0),
             "trust_radius_end needs mppi_trust_radius and must be > 0"),
            (all(level >= 2 for level in self.fsq_levels) and self.fsq_levels, "fsq_levels must be integers ≥ 2"),
            (self.num_elites <= self.num_samples + self.num_pi_trajs, "num_elites exceeds the number of trajectories"),
            (self.num_q >= 2, "num_q must be ≥ 2 (targets use the min of two heads)"),
            (min(self.latent_dim, self.horizon, self.mppi_horizon, self.iterations, self.n_step, self.batch_size) >= 1,
             "sizes and horizons must be ≥ 1"),
        ]
        for ok, message in checks:
            if not ok:
                raise DcwmError(f"agent config: {message}")
        check_values(self)  # every number in its range (config.RANGES)
        if len(self.fsq_levels) > 16 or max(self.fsq_levels) > 1024 or self.num_codes > 65536:
            raise DcwmError(f"agent config: fsq_levels {list(self.fsq_levels)} must be at most 16 levels of ≤ 1024, "
                            "≤ 65536 codes in all")
        # What the sizes cost before anything is allocated: the code layer's weights, and one batch of codes.
        codes = self.latent_dim * self.num_codes
        if codes * self.mlp_dim > 2**31 or self.batch_size * (self.horizon + 1) * codes > 2**32:
            raise DcwmError(f"agent config: latent_dim {self.latent_dim} × {self.num_codes} codes with mlp_dim {self.mlp_dim} and "
                            f"batch_size {self.batch_size} needs more than 8 GiB for one layer or 16 GiB for one batch")

    @property
    def code_channels(self) -> int:
        return len(self.fsq_levels)

    @property
    def num_codes(self) -> int:
        return math.prod(self.fsq_levels)


def load_agent_config(preset: str, overrides: dict[str, Any] | None = None, recipe: str | None = None) -> AgentConfig:
    """Values in precedence order: AgentConfig defaults < preset (configs/agent/) < recipe (configs/recipe/) < overrides.

    `recipe` None keeps the recipe named in `overrides` (a checkpoint's config) and applies no recipe file.
    """
    values = read_yaml(config_file("preset", preset))
    if recipe is not None:
        values.update(load_recipe(recipe).agent)
        values["recipe"] = recipe
    values.update(overrides or {})
    values["preset"] = preset
    return build(AgentConfig, values)
