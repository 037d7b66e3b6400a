"""Each command's own settings: one frozen dataclass per stage, the one place its defaults are written.

This module imports nothing heavy, so the CLI reads its flags' defaults (and `--help`'s "(default: …)") from
these classes without importing torch. What each stage does with them lives in its module (collect.py,
training/offline.py, training/online.py, evaluation/evaluate.py).

Where a setting comes from, lowest first (README "Recipes and presets"): the dataclass default < the preset
(configs/agent/) < the recipe (configs/recipe/) < the checkpoint < flags. Each kind of setting has one flag:
`--set` the agent (AgentConfig; planner keys included while training), `--env` the environment protocol
(EnvConfig), `--plan` how a trained agent plans (model.config.PLANNER_KEYS), named flags the command's own.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

EVAL_SEED_BASE = 10_000_000  # evaluation seeds never collide with training episodes' seeds
SCRATCH_RECIPE = "paper"  # the recipe of a from-scratch finetune that names none (a checkpoint keeps its own)


@dataclass(frozen=True)
class CollectConfig:
    task: str = "mw/reach-v3"
    policy: str = "scripted"
    episodes: int = 10
    seed: int = 0
    noise: float = 0.0
    epsilon: float = 0.0
    formats: tuple[str, ...] = ("hdf5",)
    out: str = "datasets"
    name: str | None = None  # file stem; default "<task>_<policy label>"
    cameras: tuple[str, ...] = ()
    image_size: int = 128
    overwrite: bool = False
    env: dict[str, Any] = field(default_factory=dict)  # --env: over configs/env/<suite>.yaml (and an agent policy's checkpoint)
    planner: dict[str, Any] = field(default_factory=dict)  # --plan: an agent policy's MPPI settings other than its checkpoint's

    def stem(self, task: str) -> str:
        from dcwm_pipeline.policies import policy_label

        return self.name or f"{task}_{policy_label(self.policy, self.noise, self.epsilon)}"


@dataclass(frozen=True)
class PretrainConfig:
    datasets: tuple[str, ...]
    recipe: str = "offline-to-online"  # configs/recipe/: algorithm settings and this schedule
    preset: str = "small"  # configs/agent/: sizes
    steps: int | None = None  # gradient updates; None: `epochs` passes over the training transitions
    epochs: float = 40.0  # with steps None: updates = epochs × transitions / batch size, within [min_steps, max_steps]
    min_steps: int = 1000
    max_steps: int = 10_000
    # Then prior_epochs × transitions / batch size (within [prior_min_steps, max_steps]) prior-policy-only updates on
    # the trained model (`DCWMAgent.update_prior`, ~8× cheaper than a full update): behaviour cloning needs thousands
    # of policy steps, far more than the actor gets alongside the model, and small datasets need them too.
    prior_epochs: float = 0.0
    prior_min_steps: int = 0
    out: str | None = None  # default runs/pretrain/<timestamp>_<suite>-<task>_<preset>_<seed> (run_folder)
    seed: int = 0
    device: str = "auto"
    checkpoint_every: int = 1000
    log_every: int = 50
    eval_every: int = 250
    heldout_fraction: float = 0.1
    resume: bool = False
    overwrite: bool = False
    overrides: dict[str, Any] = field(default_factory=dict)  # --set: agent settings


@dataclass(frozen=True)
class FinetuneConfig:
    task: str
    checkpoint: str | None = None
    from_scratch: bool = False
    recipe: str | None = None  # configs/recipe/; None: the checkpoint's recipe, or SCRATCH_RECIPE from scratch
    preset: str = "small"  # from scratch only; a checkpoint brings its own
    steps: int = 20_000  # online budget in env steps
    out: str | None = None
    seed: int = 0
    device: str = "auto"
    offline_ratio: float = 0.5  # least share of each batch drawn from the offline datasets (see mixed_batch)
    updates_per_step: int = 1
    act: str = "mppi"  # mppi | policy: what the agent acts with online and in its evaluations (policy: the prior, no planning)
    seed_episodes: int = 5  # from scratch: random-action episodes, then a burst of one update per seed step
    eval_every: int = 5_000  # env steps
    eval_episodes: int = 5
    checkpoint_every: int = 5_000  # env steps (taken at the next episode end)
    record: str | None = None  # also write the online episodes as a dataset (.hdf5 / .mcap)
    log_model_every: int = 0  # env steps: model logs of the next evaluation's episodes (dcwm_pipeline.model_log); 0 off
    resume: bool = False
    overwrite: bool = False
    overrides: dict[str, Any] = field(default_factory=dict)  # --set: agent settings, over the checkpoint's
    env: dict[str, Any] = field(default_factory=dict)  # --env: the protocol, over the checkpoint's (else configs/env/)


@dataclass(frozen=True)
class EvaluateConfig:
    task: str | None = None  # None: the checkpoint's task (a reference --policy needs one)
    checkpoint: str | None = None
    policy: str | None = None  # 'scripted' | 'random' instead of a checkpoint: reference rows
    mode: str = "mppi"  # mppi | policy (for checkpoints)
    episodes: int = 20
    seed: int = EVAL_SEED_BASE  # episode i uses seed + i: never a seed `collect` gave the data, the same as finetune's evaluations
    baselines: bool = True  # with a checkpoint: also the prior policy and (MetaWorld) the scripted expert, same seeds
    videos: int = 0
    camera: str = "corner2"
    video_size: int = 256
    out: str | None = None
    device: str = "auto"
    overwrite: bool = False
    env: dict[str, Any] = field(default_factory=dict)  # --env: the protocol, over the checkpoint's (else configs/env/)
    planner: dict[str, Any] = field(default_factory=dict)  # --plan: MPPI settings other than the checkpoint's
    log_model: bool = False  # with a checkpoint: per episode, an MCAP of the real episode beside the model's predictions
    # A checkpoint's episodes run this many at a time, one batched plan a step: each episode is the one it is alone
    # (rollout_batch) to float rounding (bf16 plans: returns within ~1e-4), so this changes only the speed
    # (`--log-model` runs them one at a time). None: 10 on a GPU, 4 on the CPU (`rollout.batch_size_for`).
    batch_envs: int | None = None
