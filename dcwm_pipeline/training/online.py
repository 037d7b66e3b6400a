"""`dcwm finetune`: online training in the environment with MPPI, replaying offline ∪ online data.

Read `finetune` top to bottom: build env and agent (from a pretrained checkpoint, or from scratch with random seed
episodes and then a burst of updates) → each episode (`rollout`, the one episode loop): act with MPPI plus scheduled
exploration noise (and the recipe's widening trust region), step, and after each step `updates_per_step` updates on
a batch mixed from the offline datasets and the online buffer (the rollout's step hook) → store the episode →
evaluate → checkpoint (with the online buffer and loop state, so `--resume` after a kill loses nothing but the
unfinished episode). From a checkpoint, the pretrained agent is evaluated once before the first episode
(`eval_at_start`: the row at env_step 0), with every random state it touches put back, so training is the same with or
without it. The helpers below `finetune` follow in the order it calls them.

From a multi-task checkpoint the run is for one task (`--task`): a task of its vocabulary acts and learns through its
own embedding; another gets a new embedding row (the mean of the learned ones, or a random one: `new_task_embedding`)
and the vocabulary grows by it. Its offline share is that task's datasets among the checkpoint's, with the episodes
`--dataset` adds (few-shot).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from contextlib import ExitStack
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np
import torch
import yaml

from dcwm_pipeline import run_folder
from dcwm_pipeline.agent import DCWMAgent, act_modes, load_checkpoint, own_mode, resolve_device
from dcwm_pipeline.agent.agent import POLICY_MODE
from dcwm_pipeline.agent.checkpoint import (
    CheckpointInfo,
    read_checkpoint_info,
    resolve_checkpoint,
    save_checkpoint,
)
from dcwm_pipeline.agent.config import AgentConfig, load_agent_config
from dcwm_pipeline.agent.policy import AgentPolicy
from dcwm_pipeline.config import build_with_recipe, to_dict
from dcwm_pipeline.data.episode import DatasetMetadata, Episode
from dcwm_pipeline.data.replay import Batch, ReplayBuffer, concat_batches
from dcwm_pipeline.data.sources import LoadedDatasets, load_datasets
from dcwm_pipeline.data.video import write_mp4
from dcwm_pipeline.envs import load_env_config, make_env, parse_env_id
from dcwm_pipeline.envs.base import Env, EnvConfig, EnvSpec, StepResult
from dcwm_pipeline.errors import DcwmError
from dcwm_pipeline.policies import RandomPolicy
from dcwm_pipeline.rollout import batch_size_for, rollout, rollout_seeds
from dcwm_pipeline.settings import (
    EVAL_SEED_BASE,
    ONLINE_SEED_BASE,
    SCRATCH_RECIPE,
    VIDEO_CAMERA,
    VIDEO_SIZE,
    FinetuneConfig,
    PretrainConfig,
)
from dcwm_pipeline.training.logger import MetricsLogger

METRICS = [
    "env_step",
    "episode",
    "episode_return",
    "episode_success_any",
    "episode_success_final",
    "explore_std",
    "env_steps_per_s",
    "wm_loss",
    "consistency_loss",
    "reward_loss",
    "next_code_acc",
    "critic_loss",
    "q_mean",
    "actor_loss",
    "eval_success_any",
    "eval_success_final",
    "eval_return",
    "eval_episodes",
    "eval_s",
    "elapsed_s",
]


def explore_std(cfg: AgentConfig, episode: int) -> float:
    """Exploration noise, decaying linearly from explore_start to explore_end over explore_episodes.

    `episode` counts planned episodes (the random seed episodes are not in it, as in the reference)."""
    frac = min(1.0, max(episode, 0) / max(cfg.explore_episodes, 1))
    return cfg.explore_start + frac * (cfg.explore_end - cfg.explore_start)


def trust_radius(cfg: AgentConfig, episode: int) -> float | None:
    """The planner's trust radius after `episode` planned episodes: widening on the exploration schedule."""
    start = getattr(cfg.planner, "mppi_trust_radius", None)
    if cfg.trust_radius_end is None or start is None:
        return start
    frac = min(1.0, max(episode, 0) / max(cfg.explore_episodes, 1))
    return start + frac * (cfg.trust_radius_end - start)


def check_act(act: str | None) -> None:
    """FinetuneConfig.act names a way to act: a planner or the prior policy, or None (the agent's own); checked
    before a sweep's first job, as before a finetune's folder is made."""
    if act is not None and act not in act_modes():
        raise DcwmError(f"--act must be one of {', '.join(act_modes())}, got {act!r}")


def finetune_config(start: CheckpointInfo | None = None, **given: Any) -> FinetuneConfig:
    """A FinetuneConfig from the values a user gave; the rest from the recipe's `finetune` section, then the defaults.

    The recipe is the one named, else the checkpoint's (it is recorded in its agent config), else `paper`. `start`:
    the checkpoint `given["checkpoint"]` names, when the caller has read it already (else it is read here)."""
    info = (
        start if start is not None else read_checkpoint_info(given["checkpoint"]) if given.get("checkpoint") else None
    )
    recipe = given.get("recipe") or (info.config.recipe if info else SCRATCH_RECIPE)
    if info is not None and not given.get("task") and len(info.own_tasks) > 1:
        raise DcwmError(
            f"{given['checkpoint']} learned {len(info.own_tasks)} tasks "
            f"({', '.join(info.own_tasks[:5])}{', …' if len(info.own_tasks) > 5 else ''}): give --task, one of them "
            "or a new one"
        )
    task = given.get("task") or (info.env_id if info else None)
    if task is None:
        raise DcwmError("--from-scratch needs --task (mw/<task> or dmc/<domain>-<task>)")
    return build_with_recipe(
        FinetuneConfig,
        {**given, "recipe": recipe, "task": task},
        recipe,
        "finetune",
        (AgentConfig, EnvConfig, PretrainConfig),
    )


def mixed_batch(
    offline: ReplayBuffer | None, online: ReplayBuffer, size: int, ratio: float, rng: np.random.Generator
) -> Batch:
    """A batch from offline data and the online buffer in proportion to their sizes, with at least `ratio` offline
    (not a fixed split: why, docs/guide/finetune-evaluate.md)."""
    if offline is None or online.num_slices == 0:
        n_off = 0 if offline is None else size
    else:
        online_share = min(1.0 - ratio, online.num_slices / (online.num_slices + offline.num_slices))
        n_off = int(round(size * (1.0 - online_share)))
    parts = [b.sample(n, rng) for b, n in ((offline, n_off), (online, size - n_off)) if n > 0 and b is not None]
    if len(parts) == 1:
        return parts[0]
    batch = concat_batches(parts)
    batch.best_return[:] = batch.best_return.max()  # one task's data: the best of the logged and the online episodes
    return batch


def check_finetune(cfg: FinetuneConfig) -> None:
    """The options that need nothing read: where to start, the budget, the batch mix, how to act, what to film."""
    if cfg.from_scratch == (cfg.checkpoint is not None):
        raise DcwmError("give either --checkpoint RUN_OR_CKPT or --from-scratch")
    if cfg.eval_videos > cfg.eval_episodes:
        raise DcwmError(f"--eval-videos {cfg.eval_videos} must be between 0 and --eval-episodes {cfg.eval_episodes}")
    if cfg.datasets and cfg.offline_ratio == 0:
        raise DcwmError(
            "--dataset mixes its episodes into the offline share of each batch; it needs --offline-ratio above 0"
        )
    check_act(cfg.act)


def finetune(
    cfg: FinetuneConfig,
    on_episode: Callable[[dict[str, float]], None] | None = None,
    start: CheckpointInfo | None = None,
) -> dict[str, Any]:
    """Act → step → update (after each step, in `rollout`'s hook) → store → evaluate → checkpoint, episode by episode,
    until `cfg.steps` env steps; `on_episode(row)` after each episode's row is logged. `start`: cfg.checkpoint's
    CheckpointInfo when the caller has read it already (else it is read here, once). The run folder is claimed
    until it returns."""
    with ExitStack() as held:
        return _finetune(cfg, on_episode, held, start)


def _finetune(
    cfg: FinetuneConfig,
    on_episode: Callable[[dict[str, float]], None] | None,
    held: ExitStack,
    start: CheckpointInfo | None,
) -> dict[str, Any]:
    check_finetune(cfg)
    prefix, task = parse_env_id(cfg.task)
    info = None
    if cfg.checkpoint is not None:
        info = start if start is not None else read_checkpoint_info(cfg.checkpoint)
    # The protocol: configs/env/ < the checkpoint's (a fine-tuned one's) < --env; checked before a folder is made.
    protocol = load_env_config(prefix, cfg.env, trained=info.env if info else None)
    few_shot = None
    if cfg.datasets:  # read (and checked to be this task's) before a folder is made
        few_shot = load_datasets(
            list(cfg.datasets),
            expect_env=f"{prefix}/{task}",
            expect_dims=(info.obs_dim, info.act_dim) if info else None,
        )
    agent_cfg = _agent_config(cfg, info)  # a bad --set or recipe is refused before a folder is made
    kind = "scratch" if cfg.from_scratch else "finetune"
    run_dir = run_folder.run_dir(cfg.out, "finetune", f"{prefix}/{task}", kind, cfg.seed)
    resumed = None  # the run's last checkpoint, read once, when it is resumed
    if run_folder.prepare_run_dir(run_dir, cfg.resume, cfg.overwrite, resolve_checkpoint, "finetune", held):
        resumed = read_checkpoint_info(run_dir).check_resumable(run_dir)
        if (
            resumed.extra["env_steps"] >= cfg.steps
        ):  # a complete run: nothing to do and nothing written, so re-running is safe
            return {
                "run_dir": run_dir,
                "env_steps": resumed.extra["env_steps"],
                "episodes": resumed.extra["episode"],
                "last": {},
                "act": own_mode(agent_cfg),
                "seconds": 0.0,
                "complete": True,
            }
        protocol = _resumed_protocol(cfg, prefix, run_dir, resumed.env, protocol)
    resuming = resumed is not None
    env = make_env(f"{prefix}/{task}", protocol)
    pool = [env]  # and the environments of batched evaluations, made when first needed
    try:
        run = _set_up(cfg, info, agent_cfg, env, pool, protocol, run_dir, resumed, few_shot)  # refused: no folder left
        logger = MetricsLogger(
            run_dir,
            METRICS,
            resume_step=run.state["env_steps"] if resuming else None,
            loggers=cfg.loggers,
            wandb=cfg.wandb,
            config=yaml.safe_load((run_dir / "config.yaml").read_text()),
        )
        recorder = _recorder(run, resuming)
        t0, last, row = time.perf_counter(), {}, {}
        agent, agent_cfg, state = run.agent, run.agent_cfg, run.state
        try:
            if cfg.eval_at_start and info is not None and not resuming:  # the learning curve's point at 0 online steps
                evaluation, videos = _evaluate_at_start(run)
                logger.log(
                    0, {"env_step": 0, "episode": 0, **evaluation, "elapsed_s": time.perf_counter() - t0}, videos
                )
            while state["env_steps"] < cfg.steps:
                ep_index = state["episode"]
                seed_phase = cfg.seed_episodes if cfg.from_scratch else 0
                std = explore_std(agent_cfg, ep_index - seed_phase)
                if agent_cfg.trust_radius_end is not None:  # checkpoints and evaluations keep the radius reached so far
                    agent.set_planner(mppi_trust_radius=trust_radius(agent_cfg, ep_index - seed_phase))
                episode = _episode(run, ep_index, seed_phase, std, last)  # act → step → update
                run.online.add(episode)  # store
                if recorder is not None:
                    recorder.write(episode)
                state["env_steps"] += episode.length * run.spec.action_repeat
                state["episode"] += 1
                row, videos = _row(state, episode, 1.0 if ep_index < seed_phase else std, last, t0), []
                if state["env_steps"] >= state["next_eval"] or state["env_steps"] >= cfg.steps:  # evaluate
                    evaluation, videos = _evaluate(run, _model_log_dir(run))
                    row.update(evaluation)
                    state["next_eval"] += cfg.eval_every
                logger.log(state["env_steps"], row, videos)
                if on_episode is not None:
                    on_episode(row)
                if state["env_steps"] >= state["next_checkpoint"] and state["env_steps"] < cfg.steps:  # checkpoint
                    _checkpoint(run)
                    state["next_checkpoint"] += cfg.checkpoint_every
            _checkpoint(run)
        finally:
            logger.close()
            if recorder is not None:
                recorder.close()
    finally:
        for made in pool:
            made.close()
    return {
        "run_dir": run_dir,
        "env_steps": state["env_steps"],
        "episodes": state["episode"],
        "last": row,
        "act": own_mode(agent_cfg),
        "seconds": time.perf_counter() - t0,
        "complete": False,
    }


@dataclass
class OnlineRun:
    """What the online loop works on: its folder, environment and protocol, the agent with its offline data and
    online buffer, the numpy stream its batches are drawn from, and the loop's counters (`state`, which every
    checkpoint saves and `--resume` restores)."""

    cfg: FinetuneConfig
    run_dir: Path
    env: Env
    pool: list[Env]  # env, and those of batched evaluations (`rollout_seeds` grows it)
    protocol: EnvConfig
    device: torch.device
    agent: DCWMAgent
    agent_cfg: AgentConfig
    offline: ReplayBuffer | None
    online: ReplayBuffer
    datasets: list[dict[str, Any]]
    rng: np.random.Generator
    state: dict[str, Any]
    log_block: int = 0  # model logs are written when env_steps passes a multiple of log_model_every
    task: int | None = None  # a multi-task agent's embedding row for this run's task

    @property
    def spec(self) -> EnvSpec:
        return self.env.spec


def _resumed_protocol(
    cfg: FinetuneConfig, prefix: str, run_dir: Path, trained: dict[str, Any], protocol: EnvConfig
) -> EnvConfig:
    """A resumed run keeps the protocol it ran in (runs from before it was recorded: as given); other --env values are
    refused."""
    if not trained:
        return protocol
    protocol = load_env_config(prefix, cfg.env, trained=trained)
    changed = [k for k, v in to_dict(load_env_config(prefix, trained=trained)).items() if getattr(protocol, k) != v]
    if changed:
        raise DcwmError(
            f"{run_dir} ran with {', '.join(f'{k}={trained.get(k)}' for k in changed)}; resume it with the same --env "
            "values, or none"
        )
    return protocol


def _agent_config(cfg: FinetuneConfig, info: CheckpointInfo | None) -> AgentConfig:
    """The run's agent settings: a pretrained agent's (its recipe kept) or the preset's and recipe's, --set over
    them."""
    if info is None:
        agent_cfg = load_agent_config(cfg.preset, cfg.overrides, recipe=cfg.recipe or SCRATCH_RECIPE)
    else:
        if cfg.recipe is not None and cfg.recipe != info.config.recipe:
            raise DcwmError(
                f"{cfg.checkpoint} was pretrained with the {info.config.recipe!r} recipe; a checkpoint keeps its "
                "recipe (change single settings with --set)"
            )
        agent_cfg = load_agent_config(info.config.preset, {**to_dict(info.config), **cfg.overrides})
    if cfg.act is None:
        return agent_cfg
    if cfg.act != POLICY_MODE and cfg.act != agent_cfg.planner.name:
        raise DcwmError(f"--act {cfg.act}: this agent plans with {agent_cfg.planner.name} (or --act {POLICY_MODE})")
    return replace(agent_cfg, plan=cfg.act != POLICY_MODE)  # --act: how this run acts, recorded as the agent's `plan`


def _set_up(
    cfg: FinetuneConfig,
    info: CheckpointInfo | None,
    agent_cfg: AgentConfig,
    env: Env,
    pool: list[Env],
    protocol: EnvConfig,
    run_dir: Path,
    resumed: CheckpointInfo | None,
    few_shot: LoadedDatasets | None = None,
) -> OnlineRun:
    """The agent (from the checkpoint, or new), its offline data, the online buffer and the loop state; a resumed
    run's from its last checkpoint. Then the run's config.yaml."""
    spec, device = env.spec, resolve_device(cfg.device)
    offline, datasets = None, []
    if info is not None:
        agent, offline, datasets = _load_pretrained(cfg, info, agent_cfg, spec, device)
    else:
        agent = DCWMAgent(spec.obs_dim, spec.act_dim, agent_cfg, device, seed=cfg.seed)
    task = agent.task_index(spec.env_id) if agent.tasks is not None else None
    if few_shot is not None:  # --dataset: this task's episodes join the offline share
        offline = offline if offline is not None else _buffer(spec, agent_cfg, task)
        for ep in few_shot.episodes:
            offline.add(ep)
        datasets = [*datasets, *few_shot.records]
    # the start-up is done (name kept: earlier runs' checkpoints hold it)
    state = {
        "env_steps": 0,
        "episode": 0,
        "next_eval": cfg.eval_every,
        "next_checkpoint": cfg.checkpoint_every,
        "stats_set": cfg.checkpoint is not None,
    }
    run = OnlineRun(
        cfg,
        run_dir,
        env,
        pool,
        protocol,
        device,
        agent,
        agent_cfg,
        offline,
        _buffer(spec, agent_cfg, task),
        datasets,
        np.random.default_rng(cfg.seed),
        state,
        task=task,
    )
    if resumed is not None:
        _resume(run, resumed)
    run.log_block = state["env_steps"] // cfg.log_model_every if cfg.log_model_every else 0
    tasks = {"tasks": run.agent.tasks.to_dict()} if run.agent.tasks is not None else {}
    (run_dir / "config.yaml").write_text(
        yaml.safe_dump(
            {
                "command": "finetune",
                "finetune": to_dict(cfg),
                "agent": to_dict(agent_cfg),
                "env_id": spec.env_id,
                "env": to_dict(protocol),
                "offline_datasets": datasets,
                **tasks,
            },
            sort_keys=False,
        )
    )
    return run


def _buffer(spec: EnvSpec, agent_cfg: AgentConfig, task: int | None = None) -> ReplayBuffer:
    return ReplayBuffer(spec.obs_dim, spec.act_dim, agent_cfg.horizon, agent_cfg.n_step, agent_cfg.gamma, task)


def _load_pretrained(
    cfg: FinetuneConfig, info: CheckpointInfo, agent_cfg: AgentConfig, spec: EnvSpec, device: torch.device
) -> tuple[DCWMAgent, ReplayBuffer | None, list[dict[str, Any]]]:
    """The pretrained agent with `agent_cfg` (`_agent_config`), the offline data it was trained on (a buffer
    of it, None when --offline-ratio is 0 or it has none) and their records. A multi-task agent is for `spec`'s task:
    its vocabulary grows by it when it is new, and its offline data is that task's datasets alone."""
    info.check_fits(spec, cfg.checkpoint)
    agent = DCWMAgent(spec.obs_dim, spec.act_dim, agent_cfg, device, seed=cfg.seed, tasks=info.tasks)
    agent, _ = load_checkpoint(info, agent=agent)
    records = info.datasets
    task = None
    if agent.tasks is not None:
        task = agent.add_task(spec.env_id, cfg.new_task_embedding, cfg.seed)  # its row, new when the task is not in it
        records = [d for d in info.datasets if d.get("env_id") == spec.env_id]
    offline = None
    if records and cfg.offline_ratio > 0:
        data = load_datasets([d["path"] for d in records], expect_dims=(spec.obs_dim, spec.act_dim))
        offline = _buffer(spec, agent_cfg, task)
        for ep in data.episodes:
            offline.add(ep)
    return agent, offline, info.datasets


def _resume(run: OnlineRun, rinfo: CheckpointInfo) -> None:
    """The agent, online buffer, counters and numpy stream of the run's last checkpoint `rinfo` (same task and
    settings only)."""
    spec = run.spec
    if (
        rinfo.env_id != spec.env_id or replace(rinfo.config, planner=run.agent_cfg.planner) != run.agent_cfg
    ):  # the radius: scheduled
        raise DcwmError(
            f"{run.run_dir} holds a run of {rinfo.env_id} with other settings; resume with the same task and options"
        )
    run.agent, _ = load_checkpoint(rinfo, agent=run.agent)
    run.online.load_state_arrays(
        rinfo.replay_arrays()
        or {
            "obs": np.zeros((0, spec.obs_dim)),
            "act": np.zeros((0, spec.act_dim)),
            "rew": np.zeros(0),
            "term": np.zeros(0, bool),
            "lengths": np.zeros(0, int),
        }
    )
    run.state.update({k: rinfo.extra[k] for k in run.state})
    run.rng.bit_generator.state = rinfo.extra["numpy_rng"]


def _recorder(run: OnlineRun, resuming: bool) -> Any:
    """The `--record` dataset writer (None without it); a resumed run records into a new file beside an existing one."""
    cfg, spec = run.cfg, run.spec
    if not cfg.record:
        return None
    from dcwm_pipeline.data import create_writer

    fmt = "mcap" if cfg.record.endswith(".mcap") else "hdf5"
    md = DatasetMetadata.for_env(
        spec,
        policy={"policy": "dcwm-finetune", "checkpoint": cfg.checkpoint},
        seed=cfg.seed,
    )
    record_path = Path(cfg.record)
    if resuming and record_path.exists():
        record_path = record_path.with_name(f"{record_path.stem}_from{run.state['env_steps']}{record_path.suffix}")
    return create_writer(fmt, record_path, md, overwrite=cfg.overwrite)


def online_seed(seed: int, ep_index: int) -> int:
    """The environment seed of a run's online episode `ep_index`: ONLINE_SEED_BASE + seed·10⁶ + ep_index (wrapping
    within the upper half of the 32-bit range)."""
    return ONLINE_SEED_BASE + (seed * 1_000_000 + ep_index) % ONLINE_SEED_BASE


def _episode(run: OnlineRun, ep_index: int, seed_phase: int, std: float, last: dict[str, float]) -> Episode:
    """Episode `ep_index`: one of the random seed episodes from scratch, else the agent's with its updates after each
    step (after the start-up's, before the first); the updates' last metrics go into `last`."""
    seed = online_seed(run.cfg.seed, ep_index)
    if ep_index < seed_phase:
        return rollout(run.env, RandomPolicy(run.spec.act_dim), seed)
    if not run.state["stats_set"] and run.online.episodes:
        last.update(_start_up(run))
    learning = run.offline is not None or run.online.num_slices > 0 and ep_index >= seed_phase
    episode, metrics = _learning_episode(
        run.env, run.agent, run.offline, run.online, run.cfg, seed, std, run.rng, learning, run.task
    )
    last.update(metrics)
    return episode


def _start_up(run: OnlineRun) -> dict[str, float]:
    """The reference's start-up before the first planned episode from scratch: observation statistics from the random
    seed episodes, then one update per seed step; the last update's metrics."""
    cfg, agent, online = run.cfg, run.agent, run.online
    if run.agent_cfg.obs_norm:
        mean, sd = online.obs_stats()
        agent.model.set_obs_stats(torch.as_tensor(mean, device=run.device), torch.as_tensor(sd, device=run.device))
    metrics: dict[str, float] = {}
    burst = len(online) * cfg.updates_per_step
    for i in range(burst):
        metrics.update(
            agent.update(
                mixed_batch(run.offline, online, agent.cfg.batch_size, cfg.offline_ratio, run.rng), log=i == burst - 1
            )
        )
    run.state["stats_set"] = True
    return metrics


def _learning_episode(
    env: Env,
    agent: DCWMAgent,
    offline: ReplayBuffer | None,
    online: ReplayBuffer,
    cfg: FinetuneConfig,
    seed: int,
    std: float,
    rng: np.random.Generator,
    learning: bool,
    task: int | None = None,
) -> tuple[Episode, dict[str, float]]:
    """One episode acting with MPPI (or the prior policy, `act`) + exploration noise, `updates_per_step` updates after
    each env step (`rollout`'s hook: after the step, before the next act); the last update's metrics."""
    T = env.spec.episode_length
    metrics: dict[str, float] = {}

    def update(t: int, observation: np.ndarray, action: np.ndarray, step: StepResult) -> None:
        nonlocal metrics
        ends = step.terminated or step.truncated or t == T - 1
        for i in range(
            cfg.updates_per_step
        ):  # the episode's row reports its last update's metrics: only that one computes them
            logs = ends and i == cfg.updates_per_step - 1
            metrics = (
                agent.update(mixed_batch(offline, online, agent.cfg.batch_size, cfg.offline_ratio, rng), log=logs)
                or metrics
            )

    episode = rollout(env, AgentPolicy(agent, explore_std=std, task=task), seed, on_step=update if learning else None)
    return replace(episode, info={"seed": int(seed), "explore_std": std}), metrics


def _row(state: dict[str, Any], episode: Episode, std: float, last: dict[str, float], t0: float) -> dict[str, Any]:
    """The episode's row of metrics.csv: counters, its return and success, the exploration, speed, the last update's
    metrics."""
    return {
        "env_step": state["env_steps"],
        "episode": state["episode"],
        "episode_return": episode.total_return,
        "episode_success_any": float(episode.success_any),
        "episode_success_final": float(episode.success_final),
        "explore_std": std,
        "env_steps_per_s": state["env_steps"] / (time.perf_counter() - t0),
        "elapsed_s": time.perf_counter() - t0,
        **{k: v for k, v in last.items() if k in METRICS},
    }


def _model_log_dir(run: OnlineRun) -> Path | None:
    """Where this evaluation's model logs go: <run>/model_logs/<env_step>/ at the first one past a multiple of
    log_model_every; None otherwise."""
    every, steps = run.cfg.log_model_every, run.state["env_steps"]
    if not every or steps // every <= run.log_block:
        return None
    run.log_block = steps // every
    return run.run_dir / "model_logs" / str(steps)


def _evaluate_at_start(run: OnlineRun) -> tuple[dict[str, float], list[Path]]:
    """`_evaluate` before the first online step, leaving every random state it touches as it found it: the agent's
    generator (each episode reseeds it), the global torch streams, the planner's warm start and per-episode streams."""
    agent = run.agent
    generator = agent.generator.get_state()
    cuda = [run.device.index or 0] if run.device.type == "cuda" else []
    with torch.random.fork_rng(devices=cuda):
        row, videos = _evaluate(run)
    agent.generator.set_state(generator)
    agent.reset()
    agent.planner.seed_environments(None)
    return row, videos


def _evaluate(run: OnlineRun, log_dir: Path | None = None) -> tuple[dict[str, float], list[Path]]:
    """eval_episodes seeded episodes of the agent as it is (no exploration), the first `eval_videos` of them filmed
    (<run>/videos/<env_step>/); with `log_dir`, one at a time with the camera and the planner's picture kept (model
    logs). The row holds the means, the episode count (what a plot's confidence interval needs) and the seconds it
    took; the videos' paths come beside it."""
    cfg, spec, agent = run.cfg, run.spec, run.agent
    start = time.perf_counter()
    policy = AgentPolicy(agent, task=run.task)
    seeds = [EVAL_SEED_BASE + cfg.seed * 1000 + k for k in range(cfg.eval_episodes)]
    camera = VIDEO_CAMERA if VIDEO_CAMERA in spec.cameras else spec.cameras[0]
    filmed = cfg.eval_videos
    if log_dir is not None:
        from dcwm_pipeline.agent.model_log import PlanRecorder, log_episode

        recorder = PlanRecorder(policy)
        eps = []
        for k, seed in enumerate(seeds):
            eps.append(rollout(run.env, recorder, seed, (camera,), VIDEO_SIZE if k < filmed else 128))
            # a resumed run redoes an evaluation its kill cut short
            log_episode(
                log_dir / f"episode_{k:03d}_seed{seed}.mcap",
                agent,
                eps[-1],
                recorder.plans,
                spec,
                camera,
                {"checkpoint": str(run.run_dir), "mode": policy.mode, "env_steps": run.state["env_steps"]},
                overwrite=True,
            )
    else:  # planned together (`rollout.batch_size_for`); only the filmed episodes render

        def episodes(chunk: list[int], cameras: tuple[str, ...]) -> list[Episode]:
            return list(
                rollout_seeds(
                    run.pool,
                    lambda: make_env(spec.env_id, run.protocol),
                    policy,
                    chunk,
                    batch_size_for(run.device),
                    cameras,
                    VIDEO_SIZE,
                )
            )

        eps = episodes(seeds[:filmed], (camera,)) + episodes(seeds[filmed:], ())
    folder = run.run_dir / "videos" / str(run.state["env_steps"])
    videos = [
        write_mp4(folder / f"episode_{k:03d}_seed{seed}.mp4", ep.images[camera], spec.control_freq)
        for k, (seed, ep) in enumerate(zip(seeds[:filmed], eps))
    ]
    return {
        "eval_success_any": float(np.mean([e.success_any for e in eps])),
        "eval_success_final": float(np.mean([e.success_final for e in eps])),
        "eval_return": float(np.mean([e.total_return for e in eps])),
        "eval_episodes": len(eps),
        "eval_s": time.perf_counter() - start,
    }, videos


def _checkpoint(run: OnlineRun) -> None:
    """The agent with the online buffer and the loop state (counters, numpy stream), so `--resume` loses only the
    unfinished episode."""
    save_checkpoint(
        run.run_dir,
        run.state["env_steps"],
        run.agent,
        run.spec.env_id,
        run.datasets,
        replay=run.online.state_arrays() if run.online.episodes else None,
        extra={**run.state, "numpy_rng": run.rng.bit_generator.state},
        env=to_dict(run.protocol),
    )
