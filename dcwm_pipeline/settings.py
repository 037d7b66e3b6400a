"""Each command's own settings: one frozen dataclass per stage. A field's default is written here once (and
`--help` reads it from here); a recipe may set the same key again, and then the recipe's value runs.

This module imports nothing heavy, so the CLI reads its flags' defaults (and `--help`'s "(default: …)") from
these classes without importing torch. What each stage does with them lives in its module (collect.py,
training/offline.py, training/online.py, evaluation/evaluate.py).

Where a setting comes from, lowest first (docs/guide/recipes.md): the dataclass default < the preset
(configs/agent/) < the recipe (configs/recipe/) < the checkpoint < flags. Each kind of setting has one flag:
`--set` the agent (AgentConfig; planner keys included while training), `--env` the environment protocol
(EnvConfig), `--plan` how a trained agent plans (its planner's settings, agent.planners), named flags the command's own.
Each field's allowed values are its metadata (`config.setting`), checked when the dataclass is built.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, ClassVar

from dcwm_pipeline.config import SEED_MAX, Settings, setting
from dcwm_pipeline.errors import DcwmError

LOGGERS = ("csv", "tensorboard", "wandb")  # metrics.csv is always written; the others as `loggers` names them
DEFAULT_LOGGERS = ("csv", "tensorboard")
WANDB_KEYS = ("project", "entity", "group", "name")
EVAL_SEED_BASE = 10_000_000  # evaluation seeds never collide with training episodes' seeds
# Online episodes' seeds live in the upper half of the 32-bit range: never a seed `collect` gives data (from 0, or the
# sweep's seed·100000 + offset) nor an evaluation's, so fine-tuning meets initial states its data does not hold.
ONLINE_SEED_BASE = 2**31
SCRATCH_RECIPE = "paper"  # the recipe of a from-scratch finetune that names none (a checkpoint keeps its own)
# How evaluation episodes are filmed: `evaluate --videos` unless --camera / --video-size say otherwise, and finetune's
# in-loop evaluations (`eval_videos`; an environment without this camera: its first one).
VIDEO_CAMERA, VIDEO_SIZE = "corner2", 256


def check_loggers(loggers: tuple[str, ...], wandb: dict[str, Any]) -> None:
    """Known loggers, and --wandb keys only with the wandb logger."""
    unknown = [name for name in loggers if name not in LOGGERS]
    if unknown:
        raise DcwmError(f"unknown logger {unknown[0]!r}; choose from {', '.join(LOGGERS)} (several: --logger csv,wandb)")
    bad = sorted(set(wandb) - set(WANDB_KEYS))
    if bad:
        raise DcwmError(f"--wandb {bad[0]}: not a W&B setting; choose from {', '.join(WANDB_KEYS)}")
    if wandb and "wandb" not in loggers:
        raise DcwmError("--wandb sets the W&B run; it needs --logger wandb")


@dataclass(frozen=True)
class CollectConfig(Settings):
    KIND: ClassVar[str] = "a collect option (a `dcwm collect` flag)"

    task: str = "mw/reach-v3"
    policy: str = "scripted"
    episodes: int = setting(10, low=1, high=10**7)
    seed: int = setting(0, low=0, high=SEED_MAX)
    noise: float = setting(0.0, low=0, high=100)
    epsilon: float = setting(0.0, low=0, high=1)
    formats: tuple[str, ...] = ("hdf5",)
    out: str = "datasets"
    name: str | None = None  # file stem; default "<task>_<policy label>"
    cameras: tuple[str, ...] = ()
    image_size: int = setting(128, low=16, high=1024)
    overwrite: bool = False
    env: dict[str, Any] = field(default_factory=dict)  # --env: over configs/env/<suite>.yaml (and an agent policy's checkpoint)
    planner: dict[str, Any] = field(default_factory=dict)  # --plan: an agent policy's MPPI settings other than its checkpoint's

    def stem(self, task: str) -> str:
        from dcwm_pipeline.policies import policy_label

        return self.name or f"{task}_{policy_label(self.policy, self.noise, self.epsilon)}"


@dataclass(frozen=True)
class PretrainConfig(Settings):
    KIND: ClassVar[str] = "a pretrain option (a `dcwm pretrain` flag, a recipe's pretrain:)"

    datasets: tuple[str, ...]
    recipe: str = "offline-to-online"  # configs/recipe/: algorithm settings and this schedule
    preset: str = "small"  # configs/agent/: sizes
    steps: int | None = setting(None, low=1)  # gradient updates; None: `epochs` passes over the training transitions
    epochs: float = setting(40.0, low=0, high=10**6, low_open=True)  # with steps None: updates = epochs × transitions / batch size, within [min_steps, max_steps]
    min_steps: int = setting(1000, low=1)
    max_steps: int = setting(10_000, low=1)
    # Then prior-policy-only updates on the trained model (`DCWMAgent.update_prior`, ~8× cheaper than a full update):
    # behaviour cloning needs thousands of policy steps, far more than the actor gets alongside the model, and small
    # datasets need them too. prior_steps None: prior_epochs × transitions / batch size, within [prior_min_steps, max_steps].
    prior_steps: int | None = setting(None, low=0)
    prior_epochs: float = setting(0.0, low=0, high=10**6)
    prior_min_steps: int = setting(0, low=0)
    out: str | None = None  # default runs/pretrain/<timestamp>_<suite>-<task>_<preset>_<seed> (run_folder)
    seed: int = setting(0, low=0, high=SEED_MAX)
    device: str = "auto"
    checkpoint_every: int = setting(1000, low=1)
    log_every: int = setting(50, low=1)
    eval_every: int = setting(250, low=1)
    heldout_fraction: float = setting(0.1, low=0, high=0.9)  # of each task's episodes
    # Datasets of several tasks train one agent conditioned on a learned task embedding of this size (TD-MPC2's
    # task_dim); one task's datasets build none.
    task_dim: int = setting(64, low=1, high=4096)
    # How a batch is drawn from several tasks' data: `balanced` (each task an equal share, whatever its size) or
    # `proportional` (by each task's share of the training slices, as one pooled buffer).
    task_sampling: str = setting("balanced", choices=("balanced", "proportional"))
    resume: bool = False
    overwrite: bool = False
    overrides: dict[str, Any] = field(default_factory=dict)  # --set: agent settings
    loggers: tuple[str, ...] = DEFAULT_LOGGERS  # where metrics go besides metrics.csv: tensorboard, wandb
    wandb: dict[str, str] = field(default_factory=dict)  # --wandb: project, entity, group, name of the W&B run

    def __post_init__(self) -> None:
        super().__post_init__()
        check_loggers(self.loggers, self.wandb)


@dataclass(frozen=True)
class FinetuneConfig(Settings):
    KIND: ClassVar[str] = "a finetune option (a `dcwm finetune` flag, a recipe's finetune:)"

    task: str
    checkpoint: str | None = None
    from_scratch: bool = False
    recipe: str | None = None  # configs/recipe/; None: the checkpoint's recipe, or SCRATCH_RECIPE from scratch
    preset: str = "small"  # from scratch only; a checkpoint brings its own
    steps: int = setting(20_000, low=1)  # online budget in env steps
    out: str | None = None
    seed: int = setting(0, low=0, high=SEED_MAX)
    device: str = "auto"
    offline_ratio: float = setting(0.5, low=0, high=1)  # least share of each batch drawn from the offline datasets (see mixed_batch)
    updates_per_step: int = setting(1, low=1, high=1000)
    # mppi | policy: what the agent acts with online and in its evaluations (policy: the prior, no planning), recorded
    # as its `plan` setting in the checkpoints it writes. None: the agent's own (`plan`: the checkpoint's, the recipe's).
    act: str | None = None
    seed_episodes: int = setting(5, low=0, high=10**6)  # from scratch: random-action episodes, then a burst of one update per seed step
    eval_every: int = setting(5_000, low=1)  # env steps
    eval_episodes: int = setting(5, low=1, high=10**5)
    # Film the first K episodes of each evaluation (<run>/videos/<env_step>/*.mp4, as `evaluate --videos` films them),
    # logged as W&B videos at that env step with the wandb logger; 0: none.
    eval_videos: int = setting(0, low=0, high=10**5)
    # From a checkpoint: evaluate the pretrained agent before the first online step (the row at env_step 0 of
    # metrics.csv), so the learning curve starts where offline training left it. Training is unchanged by it.
    # From scratch there is no such point: the untrained agent is not evaluated.
    eval_at_start: bool = True
    checkpoint_every: int = setting(5_000, low=1)  # env steps (taken at the next episode end)
    record: str | None = None  # also write the online episodes as a dataset (.hdf5 / .mcap)
    datasets: tuple[str, ...] = ()  # --dataset: episodes of the task mixed into the offline share (few-shot), beside the checkpoint's
    # A multi-task checkpoint and a task it has not learned: its new embedding row starts at the mean of the learned
    # rows (between the tasks it knows), or at a random unit row drawn from the run's seed.
    new_task_embedding: str = setting("mean", choices=("mean", "random"))
    log_model_every: int = setting(0, low=0)  # env steps: model logs of the next evaluation's episodes (dcwm_pipeline.agent.model_log); 0 off
    resume: bool = False
    overwrite: bool = False
    overrides: dict[str, Any] = field(default_factory=dict)  # --set: agent settings, over the checkpoint's
    env: dict[str, Any] = field(default_factory=dict)  # --env: the protocol, over the checkpoint's (else configs/env/)
    loggers: tuple[str, ...] = DEFAULT_LOGGERS  # where metrics go besides metrics.csv: tensorboard, wandb
    wandb: dict[str, str] = field(default_factory=dict)  # --wandb: project, entity, group, name of the W&B run

    def __post_init__(self) -> None:
        super().__post_init__()
        check_loggers(self.loggers, self.wandb)


@dataclass(frozen=True)
class EvaluateConfig(Settings):
    KIND: ClassVar[str] = "an evaluate option (a `dcwm evaluate` flag)"

    task: str | None = None  # None: the checkpoint's task (a reference --policy needs one)
    # --tasks: several tasks (ids and MetaWorld sets such as mt10), each evaluated as `task` is, into one eval_info.json.
    # Empty: `task`, else the checkpoint's own tasks (a multi-task pretrained checkpoint: its whole vocabulary).
    tasks: tuple[str, ...] = ()
    checkpoint: str | None = None
    policy: str | None = None  # 'scripted' | 'random' instead of a checkpoint: reference rows
    mode: str | None = None  # mppi | policy (for checkpoints); None: the agent's own way (its `plan` setting)
    episodes: int = setting(20, low=1, high=10**5)
    seed: int = setting(EVAL_SEED_BASE, low=0, high=SEED_MAX)  # episode i uses seed + i: never a seed `collect` gave the data, the same as finetune's evaluations
    baselines: bool = True  # with a checkpoint: also the prior policy and (MetaWorld) the scripted expert, same seeds
    videos: int = setting(0, low=0, high=10**5)
    camera: str = VIDEO_CAMERA
    video_size: int = setting(VIDEO_SIZE, low=16, high=1024)
    out: str | None = None
    device: str = "auto"
    overwrite: bool = False
    env: dict[str, Any] = field(default_factory=dict)  # --env: the protocol, over the checkpoint's (else configs/env/)
    planner: dict[str, Any] = field(default_factory=dict)  # --plan: MPPI settings other than the checkpoint's
    log_model: bool = False  # with a checkpoint: per episode, an MCAP of the real episode beside the model's predictions
    # A checkpoint's episodes run this many at a time, one batched plan a step: each episode is the one it is alone
    # (rollout_batch) to float rounding (bf16 plans: returns within ~1e-4), so this changes only the speed
    # (`--log-model` runs them one at a time). None: 10 on a GPU, 4 on the CPU (`rollout.batch_size_for`).
    batch_envs: int | None = setting(None, low=1, high=1000)
