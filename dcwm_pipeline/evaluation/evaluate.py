"""`dcwm evaluate`: seeded episodes of a checkpoint (acting its own way, or as --mode says: MPPI or prior policy)
or a reference policy, with eval_info.json, metrics.csv, mp4 videos and PNG plots in one folder."""

from __future__ import annotations

import csv
import dataclasses
import itertools
import json
import os
import time
from collections.abc import Callable, Iterator
from contextlib import ExitStack
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from dcwm_pipeline import run_folder
from dcwm_pipeline.agent.agent import POLICY_MODE, act_modes, own_mode
from dcwm_pipeline.config import to_dict
from dcwm_pipeline.data.video import write_mp4
from dcwm_pipeline.envs import load_env_config, make_env, parse_env_id
from dcwm_pipeline.errors import DcwmError
from dcwm_pipeline.evaluation.metrics import aggregate, bootstrap_ci
from dcwm_pipeline.evaluation.plots import (
    plot_learning_curve,
    plot_reference_comparison,
    plot_success_per_task,
    plot_training_curves,
)
from dcwm_pipeline.rollout import batch_size_for, rollout_seeds
from dcwm_pipeline.settings import EvaluateConfig


def _write_json(path: Path, data: dict[str, Any]) -> None:
    tmp = path.with_suffix(".json.partial")
    tmp.write_text(json.dumps(data, indent=2))
    os.replace(tmp, path)


def _row(ep: Any, seed: int) -> dict[str, Any]:
    return {
        "seed": seed,
        "success_any": ep.success_any,
        "success_final": ep.success_final,
        "return": ep.total_return,
        "length": ep.length,
    }


def lerobot_summary(
    env_id: str, rows: list[dict[str, Any]], max_rewards: list[float], seconds: float, video_paths: list[str]
) -> dict[str, Any]:
    """The keys `lerobot-eval` writes to its eval_info.json, with its meanings, so LeRobot readers read ours:
    one task is lerobot's single-task layout (task_group = the task, task_id 0), success = success at any step."""
    n = len(rows)
    sums = [r["return"] for r in rows]
    successes = [bool(r["success_any"]) for r in rows]
    means = {
        "avg_sum_reward": float(np.mean(sums)),
        "avg_max_reward": float(np.mean(max_rewards)),
        "pc_success": float(np.mean(successes) * 100),
    }
    timing = {"eval_s": seconds, "eval_ep_s": seconds / n}
    return {
        "per_episode": [
            {"episode_ix": i, "sum_reward": r["return"], "max_reward": m, "success": s, "seed": r["seed"]}
            for i, (r, m, s) in enumerate(zip(rows, max_rewards, successes))
        ],
        "aggregated": {**means, **timing},
        "per_task": [
            {
                "task_group": env_id,
                "task_id": 0,
                "metrics": {
                    "sum_rewards": sums,
                    "max_rewards": max_rewards,
                    "successes": successes,
                    "video_paths": video_paths,
                },
            }
        ],
        "per_group": {env_id: {**means, "n_episodes": n, "video_paths": video_paths}},
        "overall": {**means, "n_episodes": n, **timing, "video_paths": video_paths},
        "video_paths": video_paths,
    }


def lerobot_summary_tasks(results: list[TaskResult], seconds: float) -> dict[str, Any]:
    """lerobot-eval's keys for several tasks, as its `eval_policy_all` fills them: `per_task` one entry per task
    (task_group the set or task it was named by, task_id its index in the group), `per_group` and `overall` pooled
    over the group's (every) episodes; `per_episode` lists every episode with its task (a key lerobot leaves out)."""

    def means(rs: list[TaskResult]) -> dict[str, float]:
        rows = [r for t in rs for r in t.rows]
        maxes = [m for t in rs for m in t.max_rewards]
        return {
            "avg_sum_reward": float(np.mean([r["return"] for r in rows])),
            "avg_max_reward": float(np.mean(maxes)),
            "pc_success": float(np.mean([bool(r["success_any"]) for r in rows]) * 100),
        }

    n = sum(len(t.rows) for t in results)
    videos = [v for t in results for v in t.video_paths]
    groups: dict[str, list[TaskResult]] = {}
    for t in results:
        groups.setdefault(t.group, []).append(t)
    per_episode, ix = [], 0
    for t in results:
        for r, m in zip(t.rows, t.max_rewards):
            per_episode.append(
                {
                    "episode_ix": ix,
                    "sum_reward": r["return"],
                    "max_reward": m,
                    "success": bool(r["success_any"]),
                    "seed": r["seed"],
                    "task": t.task,
                    "task_group": t.group,
                    "task_id": t.task_id,
                }
            )
            ix += 1
    timing = {"eval_s": seconds, "eval_ep_s": seconds / n}
    return {
        "per_episode": per_episode,
        "aggregated": {**means(results), **timing},
        "per_task": [
            {
                "task_group": t.group,
                "task_id": t.task_id,
                "task": t.task,
                "metrics": {
                    "sum_rewards": [r["return"] for r in t.rows],
                    "max_rewards": t.max_rewards,
                    "successes": [bool(r["success_any"]) for r in t.rows],
                    "video_paths": t.video_paths,
                },
            }
            for t in results
        ],
        "per_group": {
            g: {
                **means(rs),
                "n_episodes": sum(len(t.rows) for t in rs),
                "video_paths": [v for t in rs for v in t.video_paths],
            }
            for g, rs in groups.items()
        },
        "overall": {**means(results), "n_episodes": n, **timing, "video_paths": videos},
        "video_paths": videos,
    }


def check_evaluate(cfg: EvaluateConfig) -> None:
    """The options that need nothing read: what acts, how many episodes and videos, the mode, the model log."""
    if (cfg.checkpoint is None) == (cfg.policy is None):
        raise DcwmError("give either --checkpoint or --policy (scripted|random)")
    if cfg.task is not None and cfg.tasks:
        raise DcwmError("give either --task (one task) or --tasks (several), not both")
    if cfg.planner and cfg.checkpoint is None:
        raise DcwmError("--plan sets how a checkpoint plans; it needs --checkpoint")
    if not 0 <= cfg.videos <= cfg.episodes:
        raise DcwmError(f"--videos {cfg.videos} must be between 0 and --episodes {cfg.episodes}")
    if cfg.mode is not None and cfg.mode not in act_modes():
        raise DcwmError(f"unknown --mode {cfg.mode!r}; use {' or '.join(act_modes())}")
    if cfg.log_model and cfg.checkpoint is None:
        raise DcwmError("--log-model logs a world model's predictions; it needs --checkpoint")


def evaluation_tasks(cfg: EvaluateConfig, trained: Any = None) -> list[tuple[str, tuple[str, ...]]]:
    """What is evaluated, as (group, task ids): `--tasks` (a set such as mt10 is one group), else `--task`, else the
    checkpoint's own tasks (a multi-task pretrained one: its whole vocabulary, each task its own group). A checkpoint
    acts only for the tasks it knows: a multi-task one for its vocabulary, a single-task one under --tasks only for
    its own (`--task` runs it on another task of the same sizes, as ever)."""
    from dcwm_pipeline.envs.task_sets import task_groups

    if cfg.tasks:
        groups = task_groups(cfg.tasks)
        if not groups:
            raise DcwmError("--tasks names no task: give task ids (mw/reach-v3,mw/push-v3) or a set (mt10)")
    elif cfg.task is not None:
        prefix, task = parse_env_id(cfg.task)
        groups = [(f"{prefix}/{task}", (f"{prefix}/{task}",))]
    elif trained is not None:
        groups = [(t, (t,)) for t in trained.own_tasks]
    else:
        raise DcwmError("--policy needs --task or --tasks (mw/<task> or dmc/<domain>-<task>)")
    if trained is not None:
        tasks = [t for _, ids in groups for t in ids]
        if trained.tasks is None and cfg.tasks and tasks != [trained.env_id]:
            other = next(t for t in tasks if t != trained.env_id)
            raise DcwmError(
                f"checkpoint {cfg.checkpoint} learned one task ({trained.env_id}), not {other}: --tasks evaluates a "
                f"multi-task checkpoint's tasks (--task {other} runs this one there anyway)"
            )
        for t in tasks:
            trained.check_acts_for(t, cfg.checkpoint)
    return groups


@dataclass
class Actor:
    """What an evaluation runs: a checkpoint's agent (MPPI or its prior policy) or a reference policy."""

    policy: Any
    agent: Any = None  # the checkpoint's DCWMAgent
    run_dir: Path | None = None  # the checkpoint's run folder (its metrics.csv gives the learning curve)
    env_steps: int = 0  # online env steps the checkpoint was fine-tuned for
    label: str = ""
    task: str | None = None  # the task a multi-task agent acts for


@dataclass
class TaskResult:
    """One task's evaluation: its episodes' rows, max rewards and videos, the aggregate and the baselines."""

    task: str
    group: str
    task_id: int
    spec: Any
    rows: list[dict[str, Any]]
    max_rewards: list[float]
    video_paths: list[str]
    aggregate: dict[str, Any]
    baselines: dict[str, Any]
    seconds: float
    protocol: dict[str, Any]
    label: str  # what acted, as the plots name it


def evaluate(
    cfg: EvaluateConfig, on_episode: Callable[[int, dict[str, Any]], None] | None = None, trained: Any = None
) -> dict[str, Any]:
    """cfg.episodes seeded episodes (seed, seed + 1, …) of each task → <out>/metrics.csv, eval_info.json, videos/,
    plots/; with a checkpoint also its baselines on the same seeds. `on_episode(i, row)` after each episode (i counts
    over all tasks). One task writes the single-task eval_info.json; several, one with every task's rows (`by_task`).
    `trained`: cfg.checkpoint's CheckpointInfo when the caller has read it already (else it is read here, once).
    The output folder is claimed until it returns."""
    with ExitStack() as held:
        return _evaluate_all(cfg, on_episode, held, trained)


def _evaluate_all(
    cfg: EvaluateConfig, on_episode: Callable[[int, dict[str, Any]], None] | None, held: ExitStack, trained: Any = None
) -> dict[str, Any]:
    check_evaluate(cfg)
    if cfg.checkpoint is not None:
        from dcwm_pipeline.peers import is_peer_run

        if is_peer_run(cfg.checkpoint):  # a model-free peer's run (dcwm_pipeline.peers): its policy acts
            return _evaluate_peer(cfg, on_episode, held)
        from dcwm_pipeline.agent.checkpoint import read_checkpoint_info

        trained = trained if trained is not None else read_checkpoint_info(cfg.checkpoint)
        if cfg.mode is None:  # the agent's own way: planning, or its prior policy alone (its `plan` setting)
            cfg = dataclasses.replace(cfg, mode=own_mode(trained.config))
    groups = evaluation_tasks(cfg, trained)
    tasks = [(group, k, t) for group, ids in groups for k, t in enumerate(ids)]
    pools: dict[str, list[Any]] = {}  # each task's environments (its first, and those of batched episodes)
    try:
        for _, _, task in tasks:  # every environment made and checked before a folder is
            prefix, _ = parse_env_id(task)
            env = make_env(task, load_env_config(prefix, cfg.env, trained=trained.env if trained else None))
            pools[task] = [env]
            if (cfg.videos or cfg.log_model) and cfg.camera not in env.spec.cameras:
                raise DcwmError(
                    f"unknown camera {cfg.camera!r} for {env.spec.env_id}; choose from {', '.join(env.spec.cameras)}"
                )
            if trained is not None:
                trained.check_fits(env.spec, cfg.checkpoint)
        agent = _load(cfg, trained)
        first = tasks[0][2]
        label = first if len(tasks) == 1 else f"{parse_env_id(first)[0]}/{len(tasks)}tasks"
        out = run_folder.run_dir(cfg.out, "evaluate", label, cfg.mode if cfg.checkpoint else cfg.policy, cfg.seed)
        run_folder.prepare_out_dir(out, cfg.overwrite, "evaluate", held)
        (out / "plots").mkdir(parents=True, exist_ok=True)
        start, done = time.perf_counter(), 0
        results = []
        for group, k, task in tasks:

            def counted(i: int, row: dict[str, Any], base: int = done) -> None:
                if on_episode is not None:
                    on_episode(base + i, row)

            actor = _actor(cfg, trained, agent, task)
            videos = out / "videos" if len(tasks) == 1 else out / "videos" / task.replace("/", "-")
            results.append(_evaluate_task(cfg, actor, task, group, k, pools[task], trained, out, videos, counted))
            done += cfg.episodes
        seconds = time.perf_counter() - start
        common = {
            "mode": cfg.mode if cfg.checkpoint else cfg.policy,
            "checkpoint": str(cfg.checkpoint) if cfg.checkpoint else None,
            "agent": to_dict(agent.effective_config()) if agent is not None else None,
            "planner": dict(cfg.planner),
        }
        if len(results) == 1:
            r = results[0]
            _write_csv(out / "metrics.csv", r.rows)
            eval_info = {
                "task": r.spec.env_id,
                **common,
                "protocol": r.protocol,
                "episodes": r.rows,
                "aggregate": r.aggregate,
                "baselines": r.baselines,
                **lerobot_summary(r.spec.env_id, r.rows, r.max_rewards, seconds, r.video_paths),
            }
        else:
            _write_csv(out / "metrics.csv", [{"task": r.task, **row} for r in results for row in r.rows])
            eval_info = {
                "tasks": [r.task for r in results],
                **common,
                "protocol": results[0].protocol,
                "episodes": [{"task": r.task, **row} for r in results for row in r.rows],
                "aggregate": _mean_over_tasks(results, cfg.seed),
                "by_task": {
                    r.task: {
                        "group": r.group,
                        "task_id": r.task_id,
                        "aggregate": r.aggregate,
                        "baselines": r.baselines,
                        "protocol": r.protocol,
                    }
                    for r in results
                },
                "baselines": _baselines_over_tasks(results),
                **lerobot_summary_tasks(results, seconds),
            }
        _write_json(out / "eval_info.json", eval_info)
        eval_info["out"] = str(out)
        eval_info["plots"] = [str(p) for p in _plots(results, trained, out) if p]
        return eval_info
    finally:
        for pool in pools.values():
            for made in pool:
                made.close()


def _evaluate_peer(
    cfg: EvaluateConfig, on_episode: Callable[[int, dict[str, Any]], None] | None, held: ExitStack
) -> dict[str, Any]:
    """A peer run's policy on the seeds and protocol a dcwm checkpoint is evaluated on (its own task and env protocol
    unless --task / --env say otherwise), into the same files; it has no prior policy, no planner, no model log."""
    from dcwm_pipeline.peers.run import load_peer_policy

    if cfg.mode is not None or cfg.planner or cfg.log_model or cfg.tasks:
        raise DcwmError(
            f"{cfg.checkpoint} is a model-free peer's run: --mode, --plan, --log-model and --tasks do not apply"
        )
    policy, info = load_peer_policy(cfg.checkpoint, cfg.device)
    env_steps = int(info.get("env_steps", 0))

    class Trained:  # what _evaluate_task reads of a checkpoint: the protocol it learned in
        env = info.get("env", {})

    task = cfg.task or info["env_id"]
    env = make_env(task, load_env_config(parse_env_id(task)[0], cfg.env, trained=Trained.env))
    pool = [env]
    try:
        if (env.spec.obs_dim, env.spec.act_dim) != (info["obs_dim"], info["act_dim"]):
            raise DcwmError(
                f"peer run {cfg.checkpoint} acts with observation {info['obs_dim']} and action {info['act_dim']}, not "
                f"{env.spec.env_id}'s {env.spec.obs_dim} and {env.spec.act_dim}"
            )
        out = run_folder.run_dir(cfg.out, "evaluate", task, info["peer"], cfg.seed)
        run_folder.prepare_out_dir(out, cfg.overwrite, "evaluate", held)
        (out / "plots").mkdir(parents=True, exist_ok=True)
        actor = Actor(policy, None, Path(cfg.checkpoint), env_steps, f"{info['peer']} ({info.get('library', '')})")
        start = time.perf_counter()
        r = _evaluate_task(
            dataclasses.replace(cfg, baselines=False),
            actor,
            task,
            task,
            0,
            pool,
            Trained,
            out,
            out / "videos",
            on_episode or (lambda i, row: None),
        )
        seconds = time.perf_counter() - start
    finally:
        for made in pool:
            made.close()
    _write_csv(out / "metrics.csv", r.rows)
    eval_info = {
        "task": r.spec.env_id,
        "mode": info["peer"],
        "checkpoint": str(cfg.checkpoint),
        "agent": None,
        "peer": {k: info.get(k) for k in ("peer", "library", "settings", "updates_per_step", "offline_ratio")},
        "planner": {},
        "protocol": r.protocol,
        "episodes": r.rows,
        "aggregate": r.aggregate,
        "baselines": {},
        **lerobot_summary(r.spec.env_id, r.rows, r.max_rewards, seconds, r.video_paths),
    }
    _write_json(out / "eval_info.json", eval_info)
    eval_info["out"] = str(out)
    eval_info["plots"] = [str(p) for p in _plots([r], None, out) if p]
    return eval_info


def _load(cfg: EvaluateConfig, trained: Any) -> Any:
    """The checkpoint's agent, once for every task (--plan over its planner); None for a reference policy."""
    if trained is None:
        return None
    from dcwm_pipeline.agent import load_agent

    agent = load_agent(trained, cfg.device)
    if cfg.planner:
        agent.set_planner(**cfg.planner)
    return agent


def _actor(cfg: EvaluateConfig, trained: Any, agent: Any, task: str) -> Actor:
    """The checkpoint's agent acting for `task` (a multi-task one: that task's embedding), or the reference policy."""
    if agent is None:
        return Actor(None, label=cfg.policy or "")
    from dcwm_pipeline.agent.policy import AgentPolicy

    info = trained
    for_task = task if agent.tasks is not None else None
    env_steps = int(info.extra.get("env_steps", 0))
    return Actor(
        AgentPolicy(agent, cfg.mode, source=str(info.path), task=for_task),
        agent,
        info.path.parent.parent,
        env_steps,
        f"dcwm {cfg.mode} ({'fine-tuned' if env_steps else 'pretrained, no online data'})",
        for_task,
    )


def _evaluate_task(
    cfg: EvaluateConfig,
    actor: Actor,
    task: str,
    group: str,
    task_id: int,
    pool: list[Any],
    trained: Any,
    out: Path,
    videos: Path,
    on_episode: Callable[[int, dict[str, Any]], None],
) -> TaskResult:
    """cfg.episodes episodes of one task (and its baselines on the same seeds)."""
    from dcwm_pipeline.policies import make_policy

    prefix, _ = parse_env_id(task)
    # configs/env/ < checkpoint < --env
    env_cfg = load_env_config(prefix, cfg.env, trained=trained.env if trained else None)
    spec = pool[0].spec
    if actor.policy is None:
        actor.policy = make_policy(cfg.policy, spec, seed=cfg.seed)
    batch = cfg.batch_envs or batch_size_for(actor.agent.device if actor.agent is not None else "cpu")

    def episodes(policy: Any, first: int, count: int, cams: tuple[str, ...] = ()) -> Iterator[Any]:
        return rollout_seeds(
            pool, lambda: make_env(task, env_cfg), policy, range(first, first + count), batch, cams, cfg.video_size
        )

    start = time.perf_counter()
    rows, max_rewards, video_paths = _run_episodes(cfg, actor, episodes, spec, out, videos, on_episode)
    seconds = time.perf_counter() - start
    protocol = {
        **to_dict(env_cfg),
        "episode_length": spec.episode_length,
        "control_freq": spec.control_freq,
        "seeds": [cfg.seed, cfg.seed + cfg.episodes - 1],
        "online_env_steps": actor.env_steps,
    }
    return TaskResult(
        spec.env_id,
        group,
        task_id,
        spec,
        rows,
        max_rewards,
        video_paths,
        aggregate(rows, cfg.seed),
        _baselines(cfg, actor, spec, episodes),
        seconds,
        protocol,
        actor.label,
    )


def _mean_over_tasks(results: list[TaskResult], seed: int) -> dict[str, Any]:
    """Every episode pooled (each task has as many), with the bootstrap interval over the tasks' means beside it."""
    pooled = aggregate([row for r in results for row in r.rows], seed)
    by_task = np.array([r.aggregate["success_any"] for r in results])
    return {**pooled, "tasks": len(results), "success_any_ci95_over_tasks": list(bootstrap_ci(by_task, seed))}


def _baselines_over_tasks(results: list[TaskResult]) -> dict[str, Any]:
    """Each baseline's mean over the tasks that have it."""
    names = dict.fromkeys(n for r in results for n in r.baselines)
    out = {}
    for name in names:
        aggs = [r.baselines[name] for r in results if name in r.baselines]
        out[name] = {k: float(np.mean([a[k] for a in aggs])) for k in ("success_any", "success_final", "return_mean")}
        out[name]["tasks"] = len(aggs)
    return out


def _run_episodes(
    cfg: EvaluateConfig,
    actor: Actor,
    episodes: Callable[..., Iterator[Any]],
    spec: Any,
    out: Path,
    videos: Path,
    on_episode: Callable[[int, dict[str, Any]], None] | None,
) -> tuple[list[dict[str, Any]], list[float], list[str]]:
    """The episodes' rows (with their videos and model logs), their max rewards and the videos' paths.

    The filmed episodes run apart from the rest: only they render (with --log-model every episode does)."""
    recorder = None
    if cfg.log_model:
        from dcwm_pipeline.agent.model_log import PlanRecorder, log_episode

        recorder = PlanRecorder(actor.policy)
    policy = recorder if recorder is not None else actor.policy
    filmed = (cfg.camera,)
    stream = itertools.chain(
        episodes(policy, cfg.seed, cfg.videos, filmed),
        episodes(policy, cfg.seed + cfg.videos, cfg.episodes - cfg.videos, filmed if cfg.log_model else ()),
    )
    rows, max_rewards, video_paths = [], [], []
    for i, ep in enumerate(stream):
        seed = cfg.seed + i
        video = None
        if i < cfg.videos:
            video = write_mp4(videos / f"episode_{i:03d}_seed{seed}.mp4", ep.images[cfg.camera], spec.control_freq)
            video_paths.append(str(video))
            video = str(video.relative_to(out))
        row = {**_row(ep, seed), "video": video}
        if recorder is not None:
            info = {"checkpoint": cfg.checkpoint, "mode": cfg.mode, "planner": dict(cfg.planner)}
            path = log_episode(
                videos / f"episode_{i:03d}_seed{seed}.mcap", actor.agent, ep, recorder.plans, spec, cfg.camera, info
            )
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

    others = {"prior policy": AgentPolicy(actor.agent, POLICY_MODE, task=actor.task)} if cfg.mode != POLICY_MODE else {}
    if spec.suite == "metaworld":
        others["scripted expert"] = make_policy("scripted", spec, seed=cfg.seed)
    return {
        name: aggregate(
            [_row(ep, cfg.seed + i) for i, ep in enumerate(episodes(other, cfg.seed, cfg.episodes))], cfg.seed
        )
        for name, other in others.items()
    }


def _plots(results: list[TaskResult], trained: Any, out: Path) -> list[Path | None]:
    """Success per task; on MetaWorld beside the published curves (one plot per task when several); the checkpoint's
    learning curve (with this evaluation's baselines as levels and its result as a point) and training curves when its
    run has a metrics.csv."""
    plots = [
        plot_success_per_task(
            {parse_env_id(r.task)[1]: r.aggregate for r in results}, out / "plots" / "success_per_task.png"
        )
    ]
    env_steps = int(trained.extra.get("env_steps", 0)) if trained is not None else 0
    for r in results:
        prefix, task = parse_env_id(r.task)
        if prefix == "mw":
            name = "vs_published.png" if len(results) == 1 else f"vs_published_{task}.png"
            plots.append(plot_reference_comparison(task, r.aggregate, env_steps, r.label, out / "plots" / name))
    run_dir = trained.path.parent.parent if trained is not None else None
    if run_dir is not None and (run_dir / "metrics.csv").exists():
        own = next((r for r in results if r.task == trained.env_id), results[0])  # the task the run trained on
        plots.append(
            plot_learning_curve(
                run_dir / "metrics.csv",
                out / "plots" / "learning_curve.png",
                own.task,
                own.baselines,
                (env_steps, own.aggregate) if env_steps else None,
            )
        )
        plots.append(plot_training_curves(run_dir / "metrics.csv", out / "plots" / "training_curves.png", own.task))
    return plots
