"""`dcwm finetune`: online training in the environment with MPPI, replaying offline ∪ online data.

Read top to bottom: build env and agent (from a pretrained checkpoint, or from scratch with random seed
episodes and then a burst of updates) → each episode: act with MPPI plus scheduled exploration noise (and the
recipe's widening trust region), one update per agent step on a batch mixed from the offline datasets and the
online buffer → store the episode → evaluate → checkpoint
(with the online buffer and loop state, so `--resume` after a kill loses nothing but the unfinished episode).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import replace
from datetime import datetime
from pathlib import Path
from typing import Any

import numpy as np
import torch
import yaml

from dcwm_pipeline.agent import DCWMAgent, act_modes, resolve_device
from dcwm_pipeline.agent.checkpoint import (
    check_fits,
    check_resumable,
    load_checkpoint,
    load_replay_arrays,
    prepare_run_dir,
    read_checkpoint_info,
    save_checkpoint,
)
from dcwm_pipeline.agent.config import AgentConfig, load_agent_config
from dcwm_pipeline.agent.policy import AgentPolicy
from dcwm_pipeline.config import build_with_recipe, to_dict
from dcwm_pipeline.data.episode import DatasetMetadata, Episode
from dcwm_pipeline.data.replay import Batch, ReplayBuffer
from dcwm_pipeline.envs import load_env_config, make_env, parse_env_id
from dcwm_pipeline.errors import DcwmError
from dcwm_pipeline.policies import RandomPolicy
from dcwm_pipeline.rollout import batch_size_for, rollout, rollout_seeds
from dcwm_pipeline.settings import EVAL_SEED_BASE, SCRATCH_RECIPE, FinetuneConfig
from dcwm_pipeline.training.logger import MetricsLogger

METRICS = ["env_step", "episode", "episode_return", "episode_success_any", "episode_success_final", "explore_std",
           "env_steps_per_s", "wm_loss", "consistency_loss", "reward_loss", "next_code_acc", "critic_loss", "q_mean",
           "actor_loss", "eval_success_any", "eval_success_final", "eval_return", "elapsed_s"]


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


def check_act(act: str) -> None:
    """FinetuneConfig.act names a way to act: a planner or the prior policy (checked before a sweep's first job, as
    before a finetune's folder is made)."""
    if act not in act_modes():
        raise DcwmError(f"--act must be one of {', '.join(act_modes())}, got {act!r}")


def finetune_config(**given: Any) -> FinetuneConfig:
    """A FinetuneConfig from the values a user gave; the rest from the recipe's `finetune` section, then the defaults.

    The recipe is the one named, else the checkpoint's (it is recorded in its agent config), else `paper`."""
    info = read_checkpoint_info(given["checkpoint"]) if given.get("checkpoint") else None
    recipe = given.get("recipe") or (info.config.recipe if info else SCRATCH_RECIPE)
    task = given.get("task") or (info.env_id if info else None)
    if task is None:
        raise DcwmError("--from-scratch needs --task (mw/<task> or dmc/<domain>-<task>)")
    return build_with_recipe(FinetuneConfig, {**given, "recipe": recipe, "task": task}, recipe, "finetune")


def mixed_batch(offline: ReplayBuffer | None, online: ReplayBuffer, size: int, ratio: float, rng: np.random.Generator) -> Batch:
    """A batch from offline data and the online buffer in proportion to their sizes, with at least `ratio` offline.

    A fixed 50/50 split draws half of every batch from the first online episode: on drawer-close, 100 such
    updates took a pretrained prior policy from returns of 1,200 to 5, where 100 offline-only updates kept 1,180.
    """
    if offline is None or online.num_slices == 0:
        n_off = 0 if offline is None else size
    else:
        online_share = min(1.0 - ratio, online.num_slices / (online.num_slices + offline.num_slices))
        n_off = int(round(size * (1.0 - online_share)))
    parts = [b.sample(n, rng) for b, n in ((offline, n_off), (online, size - n_off)) if n > 0 and b is not None]
    if len(parts) == 1:
        return parts[0]
    return Batch(*(np.concatenate([getattr(p, f) for p in parts]) for f in Batch.__dataclass_fields__))


def _run_dir(cfg: FinetuneConfig, task: str) -> Path:
    if cfg.out:
        return Path(cfg.out)
    kind = "scratch" if cfg.from_scratch else "finetune"
    return Path("runs") / "finetune" / f"{datetime.now():%Y%m%d-%H%M%S}_{task}_{kind}_{cfg.seed}"


def finetune(cfg: FinetuneConfig, on_episode: Callable[[dict[str, float]], None] | None = None) -> dict[str, Any]:
    if cfg.from_scratch == (cfg.checkpoint is not None):
        raise DcwmError("give either --checkpoint RUN_OR_CKPT or --from-scratch")
    if cfg.steps < 1 or not 0.0 <= cfg.offline_ratio <= 1.0:
        raise DcwmError("--steps must be ≥ 1 and --offline-ratio in [0, 1]")
    check_act(cfg.act)
    prefix, task = parse_env_id(cfg.task)
    info = read_checkpoint_info(cfg.checkpoint) if cfg.checkpoint is not None else None
    # The protocol: configs/env/ < the checkpoint's (a fine-tuned one's) < --env; checked before a folder is made.
    protocol = load_env_config(prefix, cfg.env, trained=info.env if info else None)
    run_dir = _run_dir(cfg, task)
    resuming = prepare_run_dir(run_dir, cfg.resume, cfg.overwrite)
    if resuming:
        done = check_resumable(run_dir)
        if done.extra["env_steps"] >= cfg.steps:  # a complete run: nothing to do and nothing written, so re-running is safe
            return {"run_dir": run_dir, "env_steps": done.extra["env_steps"], "episodes": done.extra["episode"], "last": {},
                    "seconds": 0.0, "complete": True}
        if done.env:  # a resumed run keeps the protocol it ran in (runs from before it was recorded: as given)
            protocol = load_env_config(prefix, cfg.env, trained=done.env)
            changed = [k for k, v in to_dict(load_env_config(prefix, trained=done.env)).items() if getattr(protocol, k) != v]
            if changed:
                raise DcwmError(f"{run_dir} ran with {', '.join(f'{k}={done.env.get(k)}' for k in changed)}; resume it with the "
                                "same --env values, or none")
    env = make_env(f"{prefix}/{task}", protocol)
    eval_envs = [env]
    spec = env.spec
    device = resolve_device(cfg.device)

    # ---- agent and offline data
    offline: ReplayBuffer | None = None
    datasets: list[dict[str, Any]] = []
    if info is not None:
        check_fits(info, spec, cfg.checkpoint)
        if cfg.recipe is not None and cfg.recipe != info.config.recipe:
            raise DcwmError(f"{cfg.checkpoint} was pretrained with the {info.config.recipe!r} recipe; a checkpoint keeps its "
                            "recipe (change single settings with --set)")
        agent_cfg = load_agent_config(info.config.preset, {**to_dict(info.config), **cfg.overrides})
        agent = DCWMAgent(spec.obs_dim, spec.act_dim, agent_cfg, device, seed=cfg.seed)
        agent, _ = load_checkpoint(info.path, agent=agent)
        datasets = info.datasets
        if datasets and cfg.offline_ratio > 0:
            from dcwm_pipeline.data.sources import load_datasets

            data = load_datasets([d["path"] for d in datasets], expect_dims=(spec.obs_dim, spec.act_dim))
            offline = ReplayBuffer(spec.obs_dim, spec.act_dim, agent_cfg.horizon, agent_cfg.n_step, agent_cfg.gamma)
            for ep in data.episodes:
                offline.add(ep)
    else:
        agent_cfg = load_agent_config(cfg.preset, cfg.overrides, recipe=cfg.recipe or SCRATCH_RECIPE)
        agent = DCWMAgent(spec.obs_dim, spec.act_dim, agent_cfg, device, seed=cfg.seed)
    online = ReplayBuffer(spec.obs_dim, spec.act_dim, agent_cfg.horizon, agent_cfg.n_step, agent_cfg.gamma)
    rng = np.random.default_rng(cfg.seed)
    state = {"env_steps": 0, "episode": 0, "next_eval": cfg.eval_every, "next_checkpoint": cfg.checkpoint_every,
             "stats_set": cfg.checkpoint is not None}  # the start-up is done (name kept: earlier runs' checkpoints hold it)
    if resuming:
        rinfo = read_checkpoint_info(run_dir)
        if rinfo.env_id != spec.env_id or replace(rinfo.config, planner=agent_cfg.planner) != agent_cfg:  # the radius: scheduled
            raise DcwmError(f"{run_dir} holds a run of {rinfo.env_id} with other settings; resume with the same task and options")
        agent, _ = load_checkpoint(run_dir, agent=agent)
        online.load_state_arrays(load_replay_arrays(run_dir) or {"obs": np.zeros((0, spec.obs_dim)), "act": np.zeros((0, spec.act_dim)),
                                                                "rew": np.zeros(0), "term": np.zeros(0, bool), "lengths": np.zeros(0, int)})
        state.update({k: rinfo.extra[k] for k in state})
        rng.bit_generator.state = rinfo.extra["numpy_rng"]

    (run_dir / "config.yaml").write_text(yaml.safe_dump({"command": "finetune", "finetune": to_dict(cfg), "agent": to_dict(agent_cfg),
                                                         "env_id": spec.env_id, "env": to_dict(protocol), "offline_datasets": datasets},
                                                        sort_keys=False))
    logger = MetricsLogger(run_dir, METRICS, resume_step=state["env_steps"] if resuming else None)
    recorder = None
    if cfg.record:
        from dcwm_pipeline.data import create_writer

        fmt = "mcap" if cfg.record.endswith(".mcap") else "hdf5"
        md = DatasetMetadata(env_id=spec.env_id, suite=spec.suite, task=spec.task, obs_dim=spec.obs_dim, act_dim=spec.act_dim,
                             action_repeat=spec.action_repeat, control_freq=spec.control_freq, max_episode_steps=spec.episode_length,
                             has_success=spec.has_success, policy={"policy": "dcwm-finetune", "checkpoint": cfg.checkpoint},
                             seed=cfg.seed)
        record_path = Path(cfg.record)
        if resuming and record_path.exists():
            record_path = record_path.with_name(f"{record_path.stem}_from{state['env_steps']}{record_path.suffix}")
        recorder = create_writer(fmt, record_path, md, overwrite=cfg.overwrite)

    def checkpoint() -> None:
        save_checkpoint(run_dir, state["env_steps"], agent, spec.env_id, datasets, replay=online.state_arrays() if online.episodes else None,
                        extra={**state, "numpy_rng": rng.bit_generator.state}, env=to_dict(protocol))

    def evaluate_now(log_dir: Path | None = None) -> dict[str, float]:
        policy = AgentPolicy(agent, cfg.act)
        if log_dir is not None:  # the same episodes, with the camera and the planner's picture kept
            from dcwm_pipeline.agent.model_log import PlanRecorder, log_episode

            recorder, camera = PlanRecorder(policy), "corner2" if "corner2" in spec.cameras else spec.cameras[0]
            eps = []
            for k in range(cfg.eval_episodes):
                seed = EVAL_SEED_BASE + cfg.seed * 1000 + k
                eps.append(rollout(env, recorder, seed, (camera,), 128))
                log_episode(log_dir / f"episode_{k:03d}_seed{seed}.mcap", agent, eps[-1], recorder.plans, spec, camera,
                            {"checkpoint": str(run_dir), "mode": cfg.act, "env_steps": state["env_steps"]},
                            overwrite=True)  # a resumed run redoes an evaluation its kill cut short
        else:
            seeds = [EVAL_SEED_BASE + cfg.seed * 1000 + k for k in range(cfg.eval_episodes)]
            eps = list(rollout_seeds(eval_envs, lambda: make_env(f"{prefix}/{task}", protocol), policy, seeds,
                                     batch_size_for(device)))  # planned together (`rollout.batch_size_for`)
        return {"eval_success_any": float(np.mean([e.success_any for e in eps])),
                "eval_success_final": float(np.mean([e.success_final for e in eps])),
                "eval_return": float(np.mean([e.total_return for e in eps]))}

    t0 = time.perf_counter()
    last: dict[str, float] = {}
    log_block = state["env_steps"] // cfg.log_model_every if cfg.log_model_every else 0  # log when a multiple of K is passed
    try:
        while state["env_steps"] < cfg.steps:
            ep_index = state["episode"]
            seed = cfg.seed * 1_000_000 + ep_index
            seed_phase = cfg.seed_episodes if cfg.from_scratch else 0
            learning = offline is not None or online.num_slices > 0 and ep_index >= seed_phase
            random_phase = ep_index < seed_phase
            std = explore_std(agent_cfg, ep_index - seed_phase)
            if agent_cfg.trust_radius_end is not None:  # checkpoints and evaluations keep the radius reached so far
                agent.set_planner(mppi_trust_radius=trust_radius(agent_cfg, ep_index - seed_phase))
            if random_phase:
                episode = rollout(env, RandomPolicy(spec.act_dim), seed)
            else:
                if not state["stats_set"] and online.episodes:
                    if agent_cfg.obs_norm:
                        mean, sd = online.obs_stats()
                        agent.model.set_obs_stats(torch.as_tensor(mean, device=device), torch.as_tensor(sd, device=device))
                    # The reference's start-up: one update per random seed step before the first planned episode.
                    burst = len(online) * cfg.updates_per_step
                    for i in range(burst):
                        last.update(agent.update(mixed_batch(offline, online, agent.cfg.batch_size, cfg.offline_ratio, rng),
                                                 log=i == burst - 1))
                    state["stats_set"] = True
                episode, metrics = _learning_episode(env, agent, offline, online, cfg, seed, std, rng, learning)
                last.update(metrics)
            online.add(episode)
            if recorder is not None:
                recorder.write(episode)
            state["env_steps"] += episode.length * spec.action_repeat
            state["episode"] += 1
            row = {"env_step": state["env_steps"], "episode": state["episode"], "episode_return": episode.total_return,
                   "episode_success_any": float(episode.success_any), "episode_success_final": float(episode.success_final),
                   "explore_std": 1.0 if random_phase else std, "env_steps_per_s": state["env_steps"] / (time.perf_counter() - t0),
                   "elapsed_s": time.perf_counter() - t0, **{k: v for k, v in last.items() if k in METRICS}}
            if state["env_steps"] >= state["next_eval"] or state["env_steps"] >= cfg.steps:
                log_dir = None
                if cfg.log_model_every and state["env_steps"] // cfg.log_model_every > log_block:
                    log_block = state["env_steps"] // cfg.log_model_every
                    log_dir = run_dir / "model_logs" / str(state["env_steps"])
                row.update(evaluate_now(log_dir))
                state["next_eval"] += cfg.eval_every
            logger.log(state["env_steps"], row)
            if on_episode is not None:
                on_episode(row)
            if state["env_steps"] >= state["next_checkpoint"] and state["env_steps"] < cfg.steps:
                checkpoint()
                state["next_checkpoint"] += cfg.checkpoint_every
        checkpoint()
    finally:
        logger.close()
        if recorder is not None:
            recorder.close()
        for made in eval_envs:
            made.close()
    return {"run_dir": run_dir, "env_steps": state["env_steps"], "episodes": state["episode"], "last": row,
            "seconds": time.perf_counter() - t0, "complete": False}


def _learning_episode(env, agent: DCWMAgent, offline, online, cfg: FinetuneConfig, seed: int, std: float,
                      rng: np.random.Generator, learning: bool) -> tuple[Episode, dict[str, float]]:
    """One episode acting with MPPI (or the prior policy, `act`) + exploration noise, `updates_per_step` updates after
    each agent step."""
    policy = AgentPolicy(agent, cfg.act, explore_std=std)
    spec = env.spec
    T = spec.episode_length
    obs = np.empty((T + 1, spec.obs_dim), np.float32)
    act = np.empty((T, spec.act_dim), np.float32)
    rew = np.empty(T, np.float32)
    term, trunc, succ = np.zeros(T, bool), np.zeros(T, bool), np.zeros(T, bool)
    policy.reset(seed)
    obs[0] = env.reset(seed)
    metrics: dict[str, float] = {}
    for t in range(T):
        act[t] = policy.act(obs[t])
        step = env.step(act[t])
        obs[t + 1], rew[t], term[t], trunc[t], succ[t] = step.observation, step.reward, step.terminated, step.truncated, step.success
        ends = step.terminated or step.truncated or t == T - 1
        if learning:  # the episode's row reports its last update's metrics: only that one computes them
            for i in range(cfg.updates_per_step):
                logs = ends and i == cfg.updates_per_step - 1
                metrics = agent.update(mixed_batch(offline, online, agent.cfg.batch_size, cfg.offline_ratio, rng), log=logs) or metrics
        if ends:
            break
    n = t + 1
    trunc[t] = trunc[t] or not term[t]
    ep = Episode(obs[: n + 1], act[:n], rew[:n], term[:n], trunc[:n], succ[:n], info={"seed": int(seed), "explore_std": std})
    return ep, metrics
