"""`dcwm evaluate`: seeded episodes of a checkpoint (MPPI or prior policy) or a reference policy, with
eval_info.json, metrics.csv, mp4 videos and PNG plots in one folder."""

from __future__ import annotations

import csv
import itertools
import json
import os
import shutil
import time
from collections.abc import Callable, Iterator
from datetime import datetime
from pathlib import Path
from typing import Any

import numpy as np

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


def _out_dir(cfg: EvaluateConfig, task: str) -> Path:
    if cfg.out:
        return Path(cfg.out)
    return Path("runs") / "evaluate" / f"{datetime.now():%Y%m%d-%H%M%S}_{task}_{cfg.seed}"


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


def evaluate(cfg: EvaluateConfig, on_episode: Callable[[int, dict[str, Any]], None] | None = None) -> dict[str, Any]:
    if (cfg.checkpoint is None) == (cfg.policy is None):
        raise DcwmError("give either --checkpoint or --policy (scripted|random)")
    if cfg.planner and cfg.checkpoint is None:
        raise DcwmError("--plan sets how a checkpoint plans; it needs --checkpoint")
    if cfg.episodes < 1:
        raise DcwmError(f"--episodes must be ≥ 1, got {cfg.episodes}")
    if not 0 <= cfg.videos <= cfg.episodes:
        raise DcwmError(f"--videos {cfg.videos} must be between 0 and --episodes {cfg.episodes}")
    if cfg.mode not in act_modes():
        raise DcwmError(f"unknown --mode {cfg.mode!r}; use {' or '.join(act_modes())}")
    if cfg.log_model and cfg.checkpoint is None:
        raise DcwmError("--log-model logs a world model's predictions; it needs --checkpoint")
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
        run_dir, env_steps, label = None, 0, cfg.policy or ""
        if cfg.checkpoint is not None:
            from dcwm_pipeline.agent.checkpoint import check_fits, load_agent
            from dcwm_pipeline.agent.policy import AgentPolicy

            info = trained
            check_fits(info, env.spec, cfg.checkpoint)
            agent = load_agent(info.path, cfg.device)
            if cfg.planner:
                agent.set_planner(**cfg.planner)
            policy = AgentPolicy(agent, cfg.mode, source=str(info.path))
            run_dir = info.path.parent.parent
            env_steps = int(info.extra.get("env_steps", 0))
            label = f"dcwm {cfg.mode} ({'fine-tuned' if env_steps else 'pretrained, no online data'})"
        else:
            from dcwm_pipeline.policies import make_policy

            policy = make_policy(cfg.policy, env.spec, seed=cfg.seed)
        out = _out_dir(cfg, task)
        if out.exists() and any(out.iterdir()):
            if not cfg.overwrite:
                raise DcwmError(f"{out} already exists; pass --overwrite to replace it")
            shutil.rmtree(out)
        (out / "plots").mkdir(parents=True, exist_ok=True)
        if cfg.log_model:
            from dcwm_pipeline.agent.model_log import PlanRecorder, log_episode

            recorder = PlanRecorder(policy)

        batch = cfg.batch_envs or batch_size_for(agent.device if cfg.checkpoint is not None else "cpu")

        def episodes(actor: Any, first: int, count: int, cams: tuple[str, ...] = ()) -> Iterator[Any]:
            return rollout_seeds(pool, lambda: make_env(f"{prefix}/{task}", env_cfg), actor, range(first, first + count), batch,
                                 cams, cfg.video_size)

        actor = recorder if cfg.log_model else policy
        filmed = (cfg.camera,)
        stream = itertools.chain(episodes(actor, cfg.seed, cfg.videos, filmed),  # the filmed episodes apart: only they render
                                 episodes(actor, cfg.seed + cfg.videos, cfg.episodes - cfg.videos, filmed if cfg.log_model else ()))
        rows, max_rewards, video_paths = [], [], []
        start = time.perf_counter()
        for i, ep in enumerate(stream):
            seed = cfg.seed + i
            cams = (cfg.camera,) if i < cfg.videos or cfg.log_model else ()
            video = None
            if cams and i < cfg.videos:
                video = write_mp4(out / "videos" / f"episode_{i:03d}_seed{seed}.mp4", ep.images[cfg.camera], env.spec.control_freq)
                video_paths.append(str(video))
                video = str(video.relative_to(out))
            row = {**_row(ep, seed), "video": video}
            if cfg.log_model:
                info = {"checkpoint": cfg.checkpoint, "mode": cfg.mode, "planner": dict(cfg.planner)}
                path = log_episode(out / "videos" / f"episode_{i:03d}_seed{seed}.mcap", agent, ep, recorder.plans, env.spec,
                                   cfg.camera, info)
                row["model_log"] = str(path.relative_to(out))
            rows.append(row)
            max_rewards.append(float(ep.rewards.max()))
            if on_episode is not None:
                on_episode(i, row)
        seconds = time.perf_counter() - start
        with open(out / "metrics.csv", "w", newline="") as fh:
            writer = csv.DictWriter(fh, fieldnames=list(rows[0]))
            writer.writeheader()
            writer.writerows(rows)
        agg = aggregate(rows, cfg.seed)
        baselines = {}
        if cfg.checkpoint is not None and cfg.baselines:
            from dcwm_pipeline.policies import make_policy

            others = {"prior policy": AgentPolicy(agent, POLICY_MODE)} if cfg.mode != POLICY_MODE else {}
            if env.spec.suite == "metaworld":
                others["scripted expert"] = make_policy("scripted", env.spec, seed=cfg.seed)
            for name, other in others.items():
                baselines[name] = aggregate([_row(ep, cfg.seed + i) for i, ep in enumerate(episodes(other, cfg.seed, cfg.episodes))],
                                            cfg.seed)
        eval_info = {
            "task": env.spec.env_id,
            "mode": cfg.mode if cfg.checkpoint else cfg.policy,
            "checkpoint": str(cfg.checkpoint) if cfg.checkpoint else None,
            "agent": to_dict(agent.effective_config()) if cfg.checkpoint else None,
            "planner": dict(cfg.planner),
            "protocol": {**to_dict(env_cfg), "episode_length": env.spec.episode_length, "control_freq": env.spec.control_freq,
                         "seeds": [cfg.seed, cfg.seed + cfg.episodes - 1], "online_env_steps": env_steps},
            "episodes": rows,
            "aggregate": agg,
            "baselines": baselines,
            **lerobot_summary(env.spec.env_id, rows, max_rewards, seconds, video_paths),
        }
        _write_json(out / "eval_info.json", eval_info)
        plots = [plot_success_per_task({task: agg}, out / "plots" / "success_per_task.png")]
        if prefix == "mw":
            plots.append(plot_reference_comparison(task, agg, env_steps, label, out / "plots" / "vs_published.png"))
        if run_dir is not None and (run_dir / "metrics.csv").exists():
            plots.append(plot_learning_curve(run_dir / "metrics.csv", out / "plots" / "learning_curve.png"))
        eval_info["out"] = str(out)
        eval_info["plots"] = [str(p) for p in plots if p]
        return eval_info
    finally:
        for made in pool:
            made.close()
