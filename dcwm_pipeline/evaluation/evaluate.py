"""`dcwm evaluate`: seeded episodes of a checkpoint (MPPI or prior policy) or a reference policy, with
eval_info.json, metrics.csv, mp4 videos and PNG plots in one folder."""

from __future__ import annotations

import csv
import itertools
import json
import os
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from dcwm_pipeline import run_folder
from dcwm_pipeline.agent.agent import POLICY_MODE, act_modes
from dcwm_pipeline.config import to_dict
from dcwm_pipeline.envs import load_env_config, make_env, parse_env_id
from dcwm_pipeline.errors import DcwmError
from dcwm_pipeline.evaluation.metrics import aggregate
from dcwm_pipeline.evaluation.plots import (
    plot_learning_curve,
    plot_reference_comparison,
    plot_success_per_task,
)
from dcwm_pipeline.evaluation.video import write_mp4
from dcwm_pipeline.rollout import batch_size_for, rollout_seeds
from dcwm_pipeline.settings import EvaluateConfig


def _write_json(path: Path, data: dict[str, Any]) -> None:
    tmp = path.with_suffix(".json.partial")
    tmp.write_text(json.dumps(data, indent=2))
    os.replace(tmp, path)


def _row(ep: Any, seed: int) -> dict[str, Any]:
    return {"seed": seed, "success_any": ep.success_any, "success_final": ep.success_final, "return": ep.total_return,
            "length": ep.length}


def lerobot_summary(env_id: str, rows: list[dict[str, Any]], max_rewards: list[float], seconds: float,
                    video_paths: list[str]) -> dict[str, Any]:
    """The keys `lerobot-eval` writes to its eval_info.json, with its meanings, so LeRobot readers read ours:
    one task is lerobot's single-task layout (task_group = the task, task_id 0), success = success at any step."""
    n = len(rows)
    sums = [r["return"] for r in rows]
    successes = [bool(r["success_any"]) for r in rows]
    means = {"avg_sum_reward": float(np.mean(sums)), "avg_max_reward": float(np.mean(max_rewards)),
             "pc_success": float(np.mean(successes) * 100)}
    timing = {"eval_s": seconds, "eval_ep_s": seconds / n}
    return {
        "per_episode": [{"episode_ix": i, "sum_reward": r["return"], "max_reward": m, "success": s, "seed": r["seed"]}
                        for i, (r, m, s) in enumerate(zip(rows, max_rewards, successes))],
        "aggregated": {**means, **timing},
        "per_task": [{"task_group": env_id, "task_id": 0, "metrics": {"sum_rewards": sums, "max_rewards": max_rewards,
                                                                      "successes": successes, "video_paths": video_paths}}],
        "per_group": {env_id: {**means, "n_episodes": n, "video_paths": video_paths}},
        "overall": {**means, "n_episodes": n, **timing, "video_paths": video_paths},
        "video_paths": video_paths,
    }


def check_evaluate(cfg: EvaluateConfig) -> None:
    """The options that need nothing read: what acts, how many episodes and videos, the mode, the model log."""
    if (cfg.checkpoint is None) == (cfg.policy is None):
        raise DcwmError("give either --checkpoint or --policy (scripted|random)")
    if cfg.planner and cfg.checkpoint is None:
        raise DcwmError("--plan sets how a checkpoint plans; it needs --checkpoint")
    if not 0 <= cfg.videos <= cfg.episodes:
        raise DcwmError(f"--videos {cfg.videos} must be between 0 and --episodes {cfg.episodes}")
    if cfg.mode not in act_modes():
        raise DcwmError(f"unknown --mode {cfg.mode!r}; use {' or '.join(act_modes())}")
    if cfg.log_model and cfg.checkpoint is None:
        raise DcwmError("--log-model logs a world model's predictions; it needs --checkpoint")


@dataclass
class Actor:
    """What an evaluation runs: a checkpoint's agent (MPPI or its prior policy) or a reference policy."""

    policy: Any
    agent: Any = None  # the checkpoint's DCWMAgent
    run_dir: Path | None = None  # the checkpoint's run folder (its metrics.csv gives the learning curve)
    env_steps: int = 0  # online env steps the checkpoint was fine-tuned for
    label: str = ""


def evaluate(cfg: EvaluateConfig, on_episode: Callable[[int, dict[str, Any]], None] | None = None) -> dict[str, Any]:
    """cfg.episodes seeded episodes (seed, seed + 1, …) → <out>/metrics.csv, eval_info.json, videos/, plots/; with a
    checkpoint also its baselines on the same seeds. `on_episode(i, row)` after each episode."""
    check_evaluate(cfg)
    trained = None
    if cfg.checkpoint is not None:
        from dcwm_pipeline.agent.checkpoint import read_checkpoint_info

        trained = read_checkpoint_info(cfg.checkpoint)
    env_id = cfg.task or (trained.env_id if trained else None)
    if env_id is None:
        raise DcwmError("--policy needs --task (mw/<task> or dmc/<domain>-<task>)")
    prefix, task = parse_env_id(env_id)
    env_cfg = load_env_config(prefix, cfg.env, trained=trained.env if trained else None)  # configs/env/ < checkpoint < --env
    env = make_env(f"{prefix}/{task}", env_cfg)
    pool = [env]  # and the environments of batched episodes, made when first needed
    try:
        if (cfg.videos or cfg.log_model) and cfg.camera not in env.spec.cameras:
            raise DcwmError(f"unknown camera {cfg.camera!r} for {env.spec.env_id}; choose from {', '.join(env.spec.cameras)}")
        actor = _actor(cfg, trained, env.spec)
        out = run_folder.run_dir(cfg.out, "evaluate", f"{prefix}/{task}", cfg.mode if cfg.checkpoint else cfg.policy, cfg.seed)
        run_folder.prepare_out_dir(out, cfg.overwrite)
        (out / "plots").mkdir(parents=True, exist_ok=True)
        batch = cfg.batch_envs or batch_size_for(actor.agent.device if cfg.checkpoint is not None else "cpu")

        def episodes(policy: Any, first: int, count: int, cams: tuple[str, ...] = ()) -> Iterator[Any]:
            return rollout_seeds(pool, lambda: make_env(f"{prefix}/{task}", env_cfg), policy, range(first, first + count), batch,
                                 cams, cfg.video_size)

        start = time.perf_counter()
        rows, max_rewards, video_paths = _run_episodes(cfg, actor, episodes, env.spec, out, on_episode)
        seconds = time.perf_counter() - start
        _write_csv(out / "metrics.csv", rows)
        agg = aggregate(rows, cfg.seed)
        eval_info = {
            "task": env.spec.env_id,
            "mode": cfg.mode if cfg.checkpoint else cfg.policy,
            "checkpoint": str(cfg.checkpoint) if cfg.checkpoint else None,
            "agent": to_dict(actor.agent.effective_config()) if cfg.checkpoint else None,
            "planner": dict(cfg.planner),
            "protocol": {**to_dict(env_cfg), "episode_length": env.spec.episode_length, "control_freq": env.spec.control_freq,
                         "seeds": [cfg.seed, cfg.seed + cfg.episodes - 1], "online_env_steps": actor.env_steps},
            "episodes": rows,
            "aggregate": agg,
            "baselines": _baselines(cfg, actor, env.spec, episodes),
            **lerobot_summary(env.spec.env_id, rows, max_rewards, seconds, video_paths),
        }
        _write_json(out / "eval_info.json", eval_info)
        eval_info["out"] = str(out)
        eval_info["plots"] = [str(p) for p in _plots(task, prefix, agg, actor, out) if p]
        return eval_info
    finally:
        for made in pool:
            made.close()


def _actor(cfg: EvaluateConfig, trained: Any, spec: Any) -> Actor:
    """The checkpoint's agent (it must fit the environment; --plan over its planner) or the reference policy."""
    if cfg.checkpoint is None:
        from dcwm_pipeline.policies import make_policy

        return Actor(make_policy(cfg.policy, spec, seed=cfg.seed), label=cfg.policy or "")
    from dcwm_pipeline.agent.checkpoint import check_fits, load_agent
    from dcwm_pipeline.agent.policy import AgentPolicy

    info = trained
    check_fits(info, spec, cfg.checkpoint)
    agent = load_agent(info.path, cfg.device)
    if cfg.planner:
        agent.set_planner(**cfg.planner)
    env_steps = int(info.extra.get("env_steps", 0))
    return Actor(AgentPolicy(agent, cfg.mode, source=str(info.path)), agent, info.path.parent.parent, env_steps,
                 f"dcwm {cfg.mode} ({'fine-tuned' if env_steps else 'pretrained, no online data'})")


def _run_episodes(cfg: EvaluateConfig, actor: Actor, episodes: Callable[..., Iterator[Any]], spec: Any, out: Path,
                  on_episode: Callable[[int, dict[str, Any]], None] | None) -> tuple[list[dict[str, Any]], list[float], list[str]]:
    """The episodes' rows (with their videos and model logs), their max rewards and the videos' paths.

    The filmed episodes run apart from the rest: only they render (with --log-model every episode does)."""
    recorder = None
    if cfg.log_model:
        from dcwm_pipeline.agent.model_log import PlanRecorder, log_episode

        recorder = PlanRecorder(actor.policy)
    policy = recorder if recorder is not None else actor.policy
    filmed = (cfg.camera,)
    stream = itertools.chain(episodes(policy, cfg.seed, cfg.videos, filmed),
                             episodes(policy, cfg.seed + cfg.videos, cfg.episodes - cfg.videos, filmed if cfg.log_model else ()))
    rows, max_rewards, video_paths = [], [], []
    for i, ep in enumerate(stream):
        seed = cfg.seed + i
        video = None
        if i < cfg.videos:
            video = write_mp4(out / "videos" / f"episode_{i:03d}_seed{seed}.mp4", ep.images[cfg.camera], spec.control_freq)
            video_paths.append(str(video))
            video = str(video.relative_to(out))
        row = {**_row(ep, seed), "video": video}
        if recorder is not None:
            info = {"checkpoint": cfg.checkpoint, "mode": cfg.mode, "planner": dict(cfg.planner)}
            path = log_episode(out / "videos" / f"episode_{i:03d}_seed{seed}.mcap", actor.agent, ep, recorder.plans, spec,
                               cfg.camera, info)
            row["model_log"] = str(path.relative_to(out))
        rows.append(row)
        max_rewards.append(float(ep.rewards.max()))
        if on_episode is not None:
            on_episode(i, row)
    return rows, max_rewards, video_paths


def _write_csv(path: Path, rows: list[dict[str, Any]]) -> None:
    with open(path, "w", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)


def _baselines(cfg: EvaluateConfig, actor: Actor, spec: Any, episodes: Callable[..., Iterator[Any]]) -> dict[str, Any]:
    """A checkpoint's baselines on the same seeds: its prior policy (when MPPI was evaluated) and, on MetaWorld, the
    scripted expert."""
    if cfg.checkpoint is None or not cfg.baselines:
        return {}
    from dcwm_pipeline.agent.policy import AgentPolicy
    from dcwm_pipeline.policies import make_policy

    others = {"prior policy": AgentPolicy(actor.agent, POLICY_MODE)} if cfg.mode != POLICY_MODE else {}
    if spec.suite == "metaworld":
        others["scripted expert"] = make_policy("scripted", spec, seed=cfg.seed)
    return {name: aggregate([_row(ep, cfg.seed + i) for i, ep in enumerate(episodes(other, cfg.seed, cfg.episodes))], cfg.seed)
            for name, other in others.items()}


def _plots(task: str, prefix: str, agg: dict[str, Any], actor: Actor, out: Path) -> list[Path | None]:
    """Success per task; on MetaWorld beside the published curves; the checkpoint's learning curve when it has one."""
    plots = [plot_success_per_task({task: agg}, out / "plots" / "success_per_task.png")]
    if prefix == "mw":
        plots.append(plot_reference_comparison(task, agg, actor.env_steps, actor.label, out / "plots" / "vs_published.png"))
    if actor.run_dir is not None and (actor.run_dir / "metrics.csv").exists():
        plots.append(plot_learning_curve(actor.run_dir / "metrics.csv", out / "plots" / "learning_curve.png"))
    return plots
