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

from dataclasses import dataclass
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


def loggers_setting() -> Any:
    """`loggers` of a training command (pretrain, finetune): where metrics go besides metrics.csv, --logger."""
    return setting(
        DEFAULT_LOGGERS,
        kind="csv",
        names=("--logger",),
        help=(
            "Where metrics go besides metrics.csv, comma-separated: tensorboard, wandb (csv alone: only metrics.csv)"
        ),
    )


def wandb_setting() -> Any:
    """`wandb` of a training command: the W&B run's settings, --wandb KEY=VALUE."""
    return setting(
        kind="keyvalue",
        factory=dict,
        help=(
            "A W&B run setting, KEY=VALUE: project, entity, group, name (else W&B's WANDB_* variables; project dcwm, "
            "name the run folder's). Offline unless logged in or WANDB_MODE says otherwise."
        ),
    )


def check_loggers(loggers: tuple[str, ...], wandb: dict[str, Any]) -> None:
    """Known loggers, and --wandb keys only with the wandb logger."""
    unknown = [name for name in loggers if name not in LOGGERS]
    if unknown:
        raise DcwmError(
            f"unknown logger {unknown[0]!r}; choose from {', '.join(LOGGERS)} (several: --logger csv,wandb)"
        )
    bad = sorted(set(wandb) - set(WANDB_KEYS))
    if bad:
        raise DcwmError(f"--wandb {bad[0]}: not a W&B setting; choose from {', '.join(WANDB_KEYS)}")
    if wandb and "wandb" not in loggers:
        raise DcwmError("--wandb sets the W&B run; it needs --logger wandb")


@dataclass(frozen=True)
class CollectConfig(Settings):
    KIND: ClassVar[str] = "a collect option (a `dcwm collect` flag)"

    task: str = setting(
        "mw/reach-v3", names=("--task", "-t"), help="mw/<task> (50 MetaWorld v3 tasks) or dmc/<domain>-<task>"
    )
    policy: str = setting(
        "scripted",
        names=("--policy", "-p"),
        help=("random | scripted (MetaWorld experts) | agent:<run or checkpoint> (a trained agent, MPPI)"),
    )
    episodes: int = setting(
        10, low=1, high=10**7, names=("--episodes", "-n"), help="Number of episodes; episode i uses seed SEED+i"
    )
    seed: int = setting(0, low=0, high=SEED_MAX, help="Seed of the first episode")
    noise: float = setting(0.0, low=0, high=100, help="Gaussian action noise σ added to the policy, then clipped")
    epsilon: float = setting(0.0, low=0, high=1, help="Probability of a uniformly random action at each step")
    formats: tuple[str, ...] = setting(
        ("hdf5",),
        kind="csv",
        names=("--format", "-f"),
        help=(
            "Comma-separated output formats: hdf5, mcap, lerobot (a LeRobot v3.0 folder <name>.lerobot), minari (a "
            "Minari dataset folder <name>-v0)"
        ),
    )
    out: str = setting("datasets", kind="path", names=("--out", "-o"), help="Output folder; one file per format")
    name: str | None = setting(None, help="File stem (default <task>_<policy>[-n<σ>][-e<ε>]).")
    cameras: tuple[str, ...] = setting(
        (), kind="csv", help="Comma-separated cameras to record, e.g. corner2 (default: {default})."
    )
    image_size: int = setting(128, low=16, high=1024, help="Square image size in pixels")
    overwrite: bool = setting(False, help="Replace existing output files.")
    env: dict[str, Any] = setting(
        kind="channel",
        factory=dict,
        help=(  # over configs/env/<suite>.yaml
            "An environment protocol setting, over configs/env/ (and an agent policy's checkpoint), e.g. --env "
            "action_repeat=1 --env max_env_steps=500."
        ),
    )
    planner: dict[str, Any] = setting(
        kind="channel",
        factory=dict,
        names=("--plan",),
        help=(
            "With --policy agent:…, plan with other MPPI settings than the checkpoint's, e.g. --plan "
            "mppi_trust_radius=0.2."
        ),
    )

    def stem(self, task: str) -> str:
        from dcwm_pipeline.policies import policy_label

        return self.name or f"{task}_{policy_label(self.policy, self.noise, self.epsilon)}"


@dataclass(frozen=True)
class PretrainConfig(Settings):
    KIND: ClassVar[str] = "a pretrain option (a `dcwm pretrain` flag, a recipe's pretrain:)"

    datasets: tuple[str, ...] = setting(
        kind="repeat",
        names=("--dataset", "-d"),
        required=True,
        help=(
            "A dataset (.hdf5, .mcap, LeRobot or Minari folder); repeat for more. Datasets of several tasks (of one "
            "observation and action size) train one agent for all of them, conditioned on a learned task embedding."
        ),
    )
    recipe: str = setting(
        "offline-to-online",
        help=(  # configs/recipe/: algorithm settings and this schedule
            "Algorithm recipe from configs/recipe/ (default: {default}; paper = the published settings)."
        ),
    )
    preset: str = setting(
        "small",
        help=(  # configs/agent/: sizes
            "Size preset from configs/agent/: small (for CPUs), paper (published), tiny"
        ),
    )
    steps: int | None = setting(
        None,
        low=1,
        help=(  # None: `epochs` passes over the training transitions
            "Total gradient updates (a resumed run continues up to this) (default: {epochs} passes over the training "
            "data, within {min_steps}–{max_steps})."
        ),
    )
    # with steps None: updates = epochs × transitions / batch size, within [min_steps, max_steps]
    epochs: float = setting(40.0, low=0, high=10**6, low_open=True)
    min_steps: int = setting(1000, low=1)
    max_steps: int = setting(10_000, low=1)
    # Then prior-policy-only updates on the trained model (`DCWMAgent.update_prior`, ~8× cheaper than a full update):
    # behaviour cloning needs thousands of policy steps, far more than the actor gets alongside the model, and small
    # datasets need them too. prior_steps None: prior_epochs × transitions / batch size, within [prior_min_steps,
    # max_steps].
    prior_steps: int | None = setting(
        None,
        low=0,
        help=(
            "Prior-policy-only updates after the model's (0: none) (default: the recipe's prior_epochs passes over "
            "the training data, at least its prior_min_steps)."
        ),
    )
    prior_epochs: float = setting(0.0, low=0, high=10**6)
    prior_min_steps: int = setting(0, low=0)
    out: str | None = setting(
        None,
        kind="path",
        names=("--out", "-o"),  # run_folder names it when not given
        help="Run folder (default runs/pretrain/<timestamp>_<suite>-<task>_<preset>_<seed>).",
    )
    seed: int = setting(0, low=0, high=SEED_MAX, help="Seed of the agent and of its data sampling")
    device: str = setting("auto", help="auto | cpu | cuda")
    checkpoint_every: int = setting(1000, low=1, help="Checkpoint every K updates, and at the end")
    eval_every: int = setting(250, low=1, help="Held-out world-model evaluation every K updates")
    log_every: int = setting(50, low=1, help="Write a metrics.csv row every K updates")
    heldout_fraction: float = setting(0.1, low=0, high=0.9)  # of each task's episodes
    # How a batch is drawn from several tasks' data: `balanced` (each task an equal share, whatever its size) or
    # `proportional` (by each task's share of the training slices, as one pooled buffer).
    task_sampling: str = setting(
        "balanced",
        choices=("balanced", "proportional"),
        help=(
            "Several tasks: balanced (each an equal share of every batch) or proportional (by its share of the data)"
        ),
    )
    # Datasets of several tasks train one agent conditioned on a learned task embedding of this size (TD-MPC2's
    # task_dim); one task's datasets build none.
    task_dim: int = setting(64, low=1, high=4096, help="Several tasks: the task embedding's size")
    resume: bool = setting(False, help="Continue the run in --out from its last checkpoint.")
    overwrite: bool = setting(False, help="Replace an existing --out.")
    loggers: tuple[str, ...] = loggers_setting()
    wandb: dict[str, str] = wandb_setting()
    overrides: dict[str, Any] = setting(
        kind="channel",
        factory=dict,
        names=("--set",),
        help=(
            "An agent setting, over the preset and the recipe (planner keys included: what the run trains and acts "
            "with), e.g. --set bc_alpha=0 --set latent_dim=128."
        ),
    )

    def __post_init__(self) -> None:
        super().__post_init__()
        check_loggers(self.loggers, self.wandb)


@dataclass(frozen=True, kw_only=True)  # fields in the order --help lists them; built by keyword only
class FinetuneConfig(Settings):
    KIND: ClassVar[str] = "a finetune option (a `dcwm finetune` flag, a recipe's finetune:)"

    checkpoint: str | None = setting(
        None,
        kind="path",
        names=("--checkpoint", "-c"),
        help="Pretrained run folder, checkpoint folder or hf://USER/NAME\\[@REV] (an agent on the Hub).",
    )
    from_scratch: bool = setting(False, help="Train the same agent with no checkpoint (random seed episodes).")
    task: str = setting(
        names=("--task", "-t"),
        help=(
            "mw/<task> or dmc/<domain>-<task> (default: the checkpoint's task; a multi-task checkpoint needs one: a "
            "task it learned, or a new one it then learns with a new task embedding)."
        ),
    )
    recipe: str | None = setting(
        None,
        help=(  # None: the checkpoint's recipe, or SCRATCH_RECIPE from scratch
            f"Algorithm recipe (configs/recipe/) for --from-scratch (default: {SCRATCH_RECIPE}); a checkpoint keeps "
            "the one it was pretrained with."
        ),
    )
    steps: int = setting(20_000, low=1, help="Online budget in env steps, action repeat included")
    preset: str = setting(
        "small", help="Size preset for --from-scratch (default: {default}); a checkpoint brings its own."
    )
    out: str | None = setting(
        None,
        kind="path",
        names=("--out", "-o"),
        help="Run folder (default runs/finetune/<timestamp>_<suite>-<task>_<finetune or scratch>_<seed>).",
    )
    seed: int = setting(0, low=0, high=SEED_MAX, help="Seed of the agent and of its data sampling")
    device: str = setting("auto", help="auto | cpu | cuda")
    offline_ratio: float = setting(
        0.5,
        low=0,
        high=1,  # least share of each batch drawn from the offline datasets (mixed_batch)
        help="Share of each batch from the checkpoint's offline datasets",
    )
    updates_per_step: int = setting(1, low=1, high=1000, help="Gradient updates per agent step")
    # mppi | policy: recorded as the agent's `plan` setting in the checkpoints it writes. None: the agent's own.
    act: str | None = setting(
        None,
        help=(
            "What the agent acts with online and in its evaluations: mppi (plan with the world model) or policy (the "
            "prior policy alone: no planning, to see what planning adds), recorded as its `plan` setting, which "
            "evaluate and collect follow (default: the agent's own, mppi unless --set plan=false)."
        ),
    )
    # From scratch: random-action episodes, then a burst of one update per seed step.
    seed_episodes: int = setting(
        5,
        low=0,
        high=10**6,
        help=("Random episodes before learning, --from-scratch (default: the recipe's, else {default})."),
    )
    eval_every: int = setting(5_000, low=1, help="Evaluate every K env steps, and at the end")
    eval_episodes: int = setting(5, low=1, high=10**5, help="Episodes per evaluation")
    eval_videos: int = setting(
        0,
        low=0,
        high=10**5,
        help=(
            f"Film the first K episodes of each evaluation: <out>/videos/<env_step>/*.mp4 (camera {VIDEO_CAMERA}, "
            f"{VIDEO_SIZE} px, as `evaluate --videos`), and with --logger wandb as W&B videos at that env step"
        ),
    )
    # The row at env_step 0 of metrics.csv; from scratch there is no such point (the untrained agent is not evaluated).
    eval_at_start: bool = setting(
        True,
        names=("--eval-at-start/--no-eval-at-start",),
        help=(
            "With --checkpoint: evaluate the pretrained agent before the first online step, the learning curve's "
            "point at 0 env steps (training is the same either way)"
        ),
    )
    checkpoint_every: int = setting(
        5_000,
        low=1,  # taken at the next episode end
        help="Checkpoint (with the online buffer) every K env steps",
    )
    log_model_every: int = setting(
        0,
        low=0,
        help=(  # dcwm_pipeline.agent.model_log
            "At the first evaluation after every K env steps, also write each episode's model log "
            "(<out>/model_logs/<env_step>/*.mcap; see `evaluate --log-model`); 0: off"
        ),
    )
    record: str | None = setting(
        None, kind="path", help="Also write the online episodes as a dataset (.hdf5 or .mcap)."
    )
    datasets: tuple[str, ...] = setting(
        (),
        kind="repeat",
        names=("--dataset", "-d"),
        help=(
            "Episodes of the task (any dataset format) mixed into the offline share of each batch beside the "
            "checkpoint's (few-shot); repeat for more."
        ),
    )
    # A new embedding row at the mean of the learned rows (between the tasks it knows), or a random unit row.
    new_task_embedding: str = setting(
        "mean",
        choices=("mean", "random"),
        help=(
            "A multi-task checkpoint and a task it has not learned: its new embedding starts at the mean of the "
            "learned ones or at a random unit row from --seed: mean | random"
        ),
    )
    resume: bool = setting(False, help="Continue the run in --out from its last checkpoint.")
    overwrite: bool = setting(False, help="Replace an existing --out (and --record file).")
    loggers: tuple[str, ...] = loggers_setting()
    wandb: dict[str, str] = wandb_setting()
    overrides: dict[str, Any] = setting(
        kind="channel",
        factory=dict,
        names=("--set",),
        help=(
            "An agent setting, over the checkpoint's (or preset and recipe; planner keys included), e.g. --set "
            "explore_episodes=50."
        ),
    )
    env: dict[str, Any] = setting(
        kind="channel",
        factory=dict,
        help=(
            "An environment protocol setting, over configs/env/ and the checkpoint's; recorded in the run's "
            "checkpoints, so evaluate and --resume use it. E.g. --env max_env_steps=500."
        ),
    )

    def __post_init__(self) -> None:
        super().__post_init__()
        check_loggers(self.loggers, self.wandb)


@dataclass(frozen=True)
class EvaluateConfig(Settings):
    KIND: ClassVar[str] = "an evaluate option (a `dcwm evaluate` flag)"

    checkpoint: str | None = setting(
        None,
        kind="path",
        names=("--checkpoint", "-c"),
        help=(
            "A run folder (its last checkpoint), a checkpoint folder, hf://USER/NAME\\[@REV] (an agent on the Hub) or "
            "a peer's run folder."
        ),
    )
    policy: str | None = setting(
        None,
        help=(  # instead of a checkpoint: reference rows
            "Evaluate a reference policy instead: scripted | random."
        ),
    )
    task: str | None = setting(
        None,
        names=("--task", "-t"),
        help=(  # a reference --policy needs one
            "mw/<task> or dmc/<domain>-<task> (default: the checkpoint's task)."
        ),
    )
    # Several tasks (ids and MetaWorld sets such as mt10), each evaluated as `task` is, into one eval_info.json.
    # Empty: `task`, else the checkpoint's own tasks (a multi-task pretrained checkpoint: its whole vocabulary).
    tasks: tuple[str, ...] = setting(
        (),
        kind="csv",
        help=(
            "Several tasks, comma-separated ids and/or MetaWorld sets (mt10, mt50, ml10-train, …), each evaluated on "
            "the same seeds into one eval_info.json (default: a multi-task checkpoint's own tasks)."
        ),
    )
    episodes: int = setting(
        20, low=1, high=10**5, names=("--episodes", "-n"), help="Episodes; episode i uses seed SEED+i"
    )
    # Episode i uses seed + i: never a seed `collect` gave the data, the same as finetune's evaluations.
    seed: int = setting(
        EVAL_SEED_BASE,
        low=0,
        high=SEED_MAX,
        help="First episode seed (default: {default}, never a seed of collected data).",
    )
    baselines: bool = setting(
        True,
        names=("--baselines/--no-baselines",),
        help=(  # with a checkpoint, same seeds
            "Also run the prior policy and (MetaWorld) the scripted expert on the same seeds, for comparison"
        ),
    )
    mode: str | None = setting(
        None,
        help=(  # None: the agent's own way (its `plan` setting)
            "mppi (plan with the world model) | policy (the prior policy alone) (default: the agent's own way, its "
            "`plan` setting: mppi, or policy for an agent fine-tuned with --act policy)."
        ),
    )
    videos: int = setting(0, low=0, high=10**5, help="Record mp4 videos of the first K episodes")
    camera: str = setting(VIDEO_CAMERA, help="Camera for the videos")
    video_size: int = setting(VIDEO_SIZE, low=16, high=1024, help="Video frame size in pixels")
    out: str | None = setting(
        None,
        kind="path",
        names=("--out", "-o"),
        help=("Output folder (default runs/evaluate/<timestamp>_<suite>-<task>_<mode or policy>_<seed>)."),
    )
    device: str = setting("auto", help="auto | cpu | cuda")
    overwrite: bool = setting(False, help="Replace an existing --out.")
    env: dict[str, Any] = setting(
        kind="channel",
        factory=dict,
        help=(  # over the checkpoint's (else configs/env/)
            "An environment protocol setting, over configs/env/ and the checkpoint's (a fine-tuned one's), e.g. --env "
            "max_env_steps=500."
        ),
    )
    planner: dict[str, Any] = setting(
        kind="channel",
        factory=dict,
        names=("--plan",),
        help=(
            "Plan with other MPPI settings than the checkpoint's, e.g. --plan mppi_trust_radius=0.2 (the offline "
            "recipe; docs/guide/finetune-evaluate.md)."
        ),
    )
    log_model: bool = setting(
        False,
        help=(  # with a checkpoint
            "Per episode, write videos/*.mcap: the real episode with the camera image beside what the model predicted "
            "(reward, value, codes, plan); Foxglove/Rerun open it, `dcwm datasets inspect` summarises it."
        ),
    )
    # Each episode is the one it is alone (rollout_batch) to float rounding (bf16 plans: returns within ~1e-4), so this
    # changes only the speed (`--log-model` runs them one at a time). None: rollout.batch_size_for.
    batch_envs: int | None = setting(
        None,
        low=1,
        high=1000,
        help=(
            "A checkpoint's episodes run this many at a time, one batched plan a step; it changes the speed, and the "
            "results only by float rounding (default: 10 on a GPU, 4 on the CPU)."
        ),
    )
