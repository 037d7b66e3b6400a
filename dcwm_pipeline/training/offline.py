"""`dcwm pretrain`: learn world model, critic and prior policy from logged datasets alone.

Read top to bottom: load datasets → hold out episodes → replay → agent → loop(update, log, evaluate,
checkpoint). A killed run resumes from its last checkpoint with the same step count, RNG and metrics.

Datasets of several tasks train one agent conditioned on a learned task embedding (its task vocabulary in the
checkpoint): each task holds out its own episodes and has its own replay buffer, and every batch gives each task its
share (`task_sampling`). Held-out metrics in metrics.csv are over a balanced batch of all tasks; at the end each task's
are written to heldout_per_task.json. One task's datasets train exactly the single-task agent, with no embedding.
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable
from contextlib import ExitStack
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
import yaml

from dcwm_pipeline import run_folder
from dcwm_pipeline.agent import DCWMAgent, load_checkpoint, resolve_device
from dcwm_pipeline.agent.checkpoint import (
    read_checkpoint_info,
    resolve_checkpoint,
    save_checkpoint,
)
from dcwm_pipeline.agent.config import AgentConfig, load_agent_config
from dcwm_pipeline.agent.tasks import TaskEntry, TaskVocabulary
from dcwm_pipeline.config import build_with_recipe, to_dict
from dcwm_pipeline.data.replay import ReplayBuffer, TaskMixture
from dcwm_pipeline.data.sources import LoadedDatasets, load_datasets
from dcwm_pipeline.envs.base import EnvConfig
from dcwm_pipeline.errors import DcwmError
from dcwm_pipeline.settings import FinetuneConfig, PretrainConfig
from dcwm_pipeline.training.logger import MetricsLogger

METRICS = [
    "wm_loss",
    "consistency_loss",
    "reward_loss",
    "next_code_acc",
    "codebook_usage",
    "critic_loss",
    "q_mean",
    "q_target",
    "actor_loss",
    "bc_loss",
    "obs_bc_loss",
    "encoder_bc_loss",
    "wm_grad_norm",
    "heldout_next_code_acc",
    "heldout_horizon_code_acc",
    "heldout_reward_mae",
    "heldout_horizon_reward_mae",
    "updates_per_s",
    "elapsed_s",
]


@dataclass
class PretrainResult:
    run_dir: Path
    step: int
    metrics: dict[str, float]
    seconds: float
    prior_steps: int = 0  # policy-only updates after the model's
    tasks: tuple[str, ...] = ()  # a multi-task run's task vocabulary, in embedding order
    heldout_per_task: dict[str, dict[str, float]] | None = None  # a multi-task run's held-out metrics, per task
    complete: bool = False  # resumed a run that had already done its updates: nothing was trained or written


@dataclass
class Replays:
    """The training and held-out data as the loop samples them: one buffer (one task) or a TaskMixture of one buffer
    per task, the held-out episodes' indices (over all datasets' episodes, in order) and a multi-task vocabulary."""

    train: ReplayBuffer | TaskMixture
    heldout: ReplayBuffer | TaskMixture
    heldout_idx: list[int]
    tasks: TaskVocabulary | None = None
    heldout_by_task: dict[str, ReplayBuffer] | None = None


def _split(n: int, fraction: float, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """Held-out episode indices (at least one when there are two or more episodes) and the rest."""
    order = rng.permutation(n)
    k = min(n - 1, max(1, int(round(n * fraction)))) if n >= 2 and fraction > 0 else 0
    return np.sort(order[k:]), np.sort(order[:k])


def split_replays(
    data: LoadedDatasets, cfg: PretrainConfig, agent_cfg: AgentConfig, rng: np.random.Generator
) -> Replays:
    """Hold out `heldout_fraction` of the episodes and fill the replay: one buffer for one task; for several, one per
    task (each holding out its own share, so every task is measured), sampled by `task_sampling`."""
    md = data.metadata

    def buffer(task: int | None = None) -> ReplayBuffer:
        return ReplayBuffer(md.obs_dim, md.act_dim, agent_cfg.horizon, agent_cfg.n_step, agent_cfg.gamma, task)

    if len(data.tasks) == 1:
        train_idx, heldout_idx = _split(len(data.episodes), cfg.heldout_fraction, rng)
        train, heldout = buffer(), buffer()
        for i in train_idx:
            train.add(data.episodes[i])
        for i in heldout_idx:
            heldout.add(data.episodes[i])
        if train.num_slices == 0:
            raise DcwmError(f"no training episode has the {agent_cfg.horizon} steps a horizon slice needs")
        return Replays(train, heldout, heldout_idx.tolist())
    trains, heldouts, held, entries = [], [], [], []
    for k, task in enumerate(data.tasks):
        idx = np.array([i for i, t in enumerate(data.episode_tasks) if t == task])
        train_idx, heldout_idx = _split(len(idx), cfg.heldout_fraction, rng)
        trains.append(buffer(k))
        heldouts.append(buffer(k))
        for i in idx[train_idx]:
            trains[-1].add(data.episodes[i])
        for i in idx[heldout_idx]:
            heldouts[-1].add(data.episodes[i])
        held += idx[heldout_idx].tolist()
        if trains[-1].num_slices == 0:
            raise DcwmError(f"no training episode of {task} has the {agent_cfg.horizon} steps a horizon slice needs")
        entries.append(TaskEntry(task, md.obs_dim, md.act_dim, len(trains[-1])))
    return Replays(
        TaskMixture(trains, cfg.task_sampling),
        TaskMixture(heldouts, "balanced"),
        sorted(held),
        TaskVocabulary(tuple(entries), cfg.task_dim),
        {t: b for t, b in zip(data.tasks, heldouts) if b.num_slices},
    )


def prior_steps(cfg: PretrainConfig, transitions: int, batch_size: int) -> int:
    """The number of policy-only updates after the model's: as asked, else set by the data's size."""
    if cfg.prior_steps is not None:
        return cfg.prior_steps
    return int(min(cfg.max_steps, max(cfg.prior_min_steps, round(cfg.prior_epochs * transitions / batch_size))))


def auto_steps(cfg: PretrainConfig, transitions: int, batch_size: int) -> int:
    """Updates set by the data's size, so a user need not know how many a dataset needs."""
    return int(min(cfg.max_steps, max(cfg.min_steps, round(cfg.epochs * transitions / batch_size))))


def pretrain_config(**given: Any) -> PretrainConfig:
    """A PretrainConfig from the values a user gave; the rest from the recipe's `pretrain` section, then the
    defaults."""
    recipe = given.get("recipe") or PretrainConfig.recipe
    return build_with_recipe(
        PretrainConfig, {**given, "recipe": recipe}, recipe, "pretrain", (AgentConfig, EnvConfig, FinetuneConfig)
    )


def pretrain(
    cfg: PretrainConfig, on_step: Callable[[int, int, dict[str, float]], None] | None = None
) -> PretrainResult:
    """Train; `on_step(step, total_steps, metrics)` after every update. The run folder is claimed until it returns."""
    with ExitStack() as held:
        return _pretrain(cfg, on_step, held)


def _pretrain(
    cfg: PretrainConfig, on_step: Callable[[int, int, dict[str, float]], None] | None, held: ExitStack
) -> PretrainResult:
    agent_cfg = load_agent_config(cfg.preset, cfg.overrides, recipe=cfg.recipe)
    data = load_datasets(list(cfg.datasets))
    md = data.metadata
    label = md.env_id if len(data.tasks) == 1 else f"{md.env_id.partition('/')[0]}/{len(data.tasks)}tasks"
    run_dir = run_folder.run_dir(cfg.out, "pretrain", label, cfg.preset, cfg.seed)
    # these two refuse (no CUDA; data too short for a horizon) before a folder is made
    device = resolve_device(cfg.device)
    rng = np.random.default_rng(cfg.seed)
    replays = split_replays(data, cfg, agent_cfg, rng)

    start_step, prior_done = 0, False
    if run_folder.prepare_run_dir(run_dir, cfg.resume, cfg.overwrite, resolve_checkpoint, "pretrain", held):
        info = read_checkpoint_info(run_dir)
        if info.config != agent_cfg:
            raise DcwmError(
                f"{run_dir} was trained with preset {info.config.preset!r} and other settings; resume with the same "
                "--preset/--set, or start a new --out"
            )
        if info.env_id != md.env_id or (info.tasks.ids if info.tasks else (info.env_id,)) != data.tasks:
            raise DcwmError(
                f"{run_dir} holds a checkpoint of {', '.join(info.tasks.ids if info.tasks else (info.env_id,))}, the "
                f"datasets are of {', '.join(data.tasks)}"
            )
        start_step = info.step
        prior_done = bool(info.extra.get("prior_steps_done"))  # the last save came after the policy-only updates

    train, heldout = replays.train, replays.heldout
    total_steps = cfg.steps or auto_steps(cfg, len(train), agent_cfg.batch_size)
    n_prior = prior_steps(cfg, len(train), agent_cfg.batch_size)
    if start_step >= total_steps and (prior_done or not n_prior) and start_step:  # nothing left: like finetune's
        return PretrainResult(run_dir, start_step, {}, 0.0, complete=True)

    agent = DCWMAgent(md.obs_dim, md.act_dim, agent_cfg, device, seed=cfg.seed, tasks=replays.tasks)
    if agent_cfg.obs_norm:
        mean, std = train.obs_stats()
        agent.model.set_obs_stats(torch.as_tensor(mean, device=device), torch.as_tensor(std, device=device))
    if start_step:
        agent, info = load_checkpoint(info, agent=agent)  # the checkpoint read above, once
        rng.bit_generator.state = info.extra["numpy_rng"]
    heldout_batch = heldout.sample(512, np.random.default_rng(cfg.seed + 1)) if heldout.num_slices else None

    tasks = {"tasks": replays.tasks.to_dict()} if replays.tasks else {}
    resolved = {
        "command": "pretrain",
        "pretrain": {**to_dict(cfg), "steps": total_steps, "prior_steps": n_prior},
        "agent": to_dict(agent_cfg),
        "env_id": md.env_id,
        **tasks,
        "datasets": data.records,
        "heldout_episodes": replays.heldout_idx,
        "device": str(device),
    }
    (run_dir / "config.yaml").write_text(yaml.safe_dump(resolved, sort_keys=False))
    logger = MetricsLogger(
        run_dir,
        METRICS,
        resume_step=start_step if start_step else None,
        loggers=cfg.loggers,
        wandb=cfg.wandb,
        config=resolved,
    )

    def checkpoint(step: int) -> None:
        save_checkpoint(run_dir, step, agent, md.env_id, data.records, extra={"numpy_rng": rng.bit_generator.state})

    t0 = time.perf_counter()
    window_start, window_steps = t0, 0
    metrics: dict[str, float] = {}
    step = start_step
    try:
        for step in range(start_step + 1, total_steps + 1):
            logs = step % cfg.log_every == 0 or step == total_steps  # metrics cost syncs: only the rows written pay
            new = agent.update(train.sample(agent_cfg.batch_size, rng), log=logs)
            metrics = new or metrics
            window_steps += 1
            if step % cfg.eval_every == 0 and heldout_batch is not None:
                metrics.update(agent.evaluate_model(heldout_batch))
            if logs:
                now = time.perf_counter()
                metrics["updates_per_s"] = window_steps / max(now - window_start, 1e-9)
                metrics["elapsed_s"] = now - t0
                window_start, window_steps = now, 0
                logger.log(step, metrics)
            if on_step is not None:
                on_step(step, total_steps, metrics)
            if step % cfg.checkpoint_every == 0 and step != total_steps:
                checkpoint(step)
        if n_prior and not (start_step == total_steps and prior_done):
            for _ in range(n_prior):
                metrics.update(agent.update_prior(train.sample(agent_cfg.batch_size, rng)))
        if heldout_batch is not None:
            metrics.update(agent.evaluate_model(heldout_batch))
        per_task = None
        if replays.heldout_by_task is not None:  # each task's own held-out episodes, as the pooled batch is drawn
            per_task = {
                task: agent.evaluate_model(buf.sample(512, np.random.default_rng(cfg.seed + 1)))
                for task, buf in replays.heldout_by_task.items()
            }
            (run_dir / "heldout_per_task.json").write_text(json.dumps(per_task, indent=1))
        save_checkpoint(
            run_dir,
            step,
            agent,
            md.env_id,
            data.records,
            extra={"numpy_rng": rng.bit_generator.state, "prior_steps_done": n_prior > 0},
        )
    finally:
        logger.close()
    return PretrainResult(
        run_dir, step, metrics, time.perf_counter() - t0, n_prior, data.tasks if replays.tasks else (), per_task
    )
