"""What every peer's run shares, whatever library trains it: the run folder claimed and the data read as `dcwm
finetune` reads them, the online budget in whole episodes (the env itself, seeded as dcwm's fine-tuning seeds it, is
`envs.gymnasium_env.GymnasiumEnv`), each episode's row in metrics.csv with its evaluations, the run record (peer.json),
and the policy that `dcwm evaluate` rebuilds from a run folder.

No library is imported here: each peer's module (rlpd.py, d3rlpy_peers.py) brings its own.
"""

from __future__ import annotations

import csv
import importlib
import json
import math
import time
from collections.abc import Callable
from contextlib import ExitStack
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from dcwm_pipeline import run_folder
from dcwm_pipeline.config import to_dict
from dcwm_pipeline.data.sources import load_datasets
from dcwm_pipeline.envs import load_env_config, make_env, parse_env_id
from dcwm_pipeline.envs.base import Env
from dcwm_pipeline.errors import DcwmError
from dcwm_pipeline.peers import PEER_FILE, WEIGHTS_FILE, peer, read_peer_run
from dcwm_pipeline.peers.config import load_peer_config, to_plain
from dcwm_pipeline.rollout import rollout_seeds
from dcwm_pipeline.settings import EVAL_SEED_BASE, FinetuneConfig

# metrics.csv: the eval_* columns as dcwm finetune's
COLUMNS = [
    "env_step",
    "episode",
    "episode_return",
    "episode_success",
    "eval_success_any",
    "eval_success_final",
    "eval_return",
    "eval_episodes",
    "elapsed_s",
]


class PeerPolicy:
    """A trained peer acting deterministically (its actor's mean action), as dcwm's policies act in `rollout`."""

    def __init__(self, act: Callable[[np.ndarray], np.ndarray], name: str, source: str = "") -> None:
        self._act, self.name, self.source = act, name, source

    def reset(self, seed: int) -> None:  # deterministic: nothing to reseed
        pass

    def act(self, observation: np.ndarray) -> np.ndarray:
        return np.asarray(self._act(np.asarray(observation, np.float32)), np.float32)

    def describe(self) -> dict[str, Any]:
        return {"policy": self.name, "checkpoint": self.source}


@dataclass
class PeerRun:
    """One peer's fine-tuning run: its folder (claimed), data, environments and budget."""

    name: str
    cfg: FinetuneConfig
    settings: Any  # the peer's settings dataclass (configs/peers/<name>.yaml with the overrides)
    task: str
    protocol: Any
    data: Any  # load_datasets' answer
    run_dir: Path
    pool: list[Env]  # the online env, then the evaluations' own
    episodes: int  # the online budget: whole episodes, as `dcwm finetune` runs
    held: ExitStack  # the folder's claim, the environments and metrics.csv: released together
    t0: float = field(default_factory=time.perf_counter)

    @property
    def spec(self) -> Any:
        return self.pool[0].spec

    @property
    def agent_steps(self) -> int:
        return self.episodes * self.spec.episode_length


def start_run(name: str, cfg: FinetuneConfig, datasets: list[str], held: ExitStack) -> PeerRun:
    """Settings built, data read (any format `load_datasets` reads), the run folder claimed until `held` closes."""
    settings = load_peer_config(name, cfg.overrides)
    prefix, env_name = parse_env_id(cfg.task)
    task = f"{prefix}/{env_name}"
    if not datasets:
        raise DcwmError(f"the {name} peer learns from offline data: give its datasets (a sweep's collect stage)")
    data = load_datasets(list(datasets), expect_env=task)
    protocol = load_env_config(prefix, cfg.env)
    run_dir = run_folder.run_dir(cfg.out, "finetune", task, name, cfg.seed)
    run_folder.prepare_run_dir(run_dir, False, cfg.overwrite, lambda _: None, "finetune", held)
    pool = [make_env(task, protocol), make_env(task, protocol)]
    held.callback(lambda: [made.close() for made in pool])
    spec = pool[0].spec
    episodes = math.ceil(cfg.steps / (spec.episode_length * spec.action_repeat))
    return PeerRun(name, cfg, settings, task, protocol, data, run_dir, pool, episodes, held)


def evaluate_policy(run: PeerRun, policy: PeerPolicy) -> dict[str, float]:
    """The seeds finetune's in-loop evaluations use: EVAL_SEED_BASE + seed·1000 + k."""
    cfg = run.cfg
    seeds = [EVAL_SEED_BASE + cfg.seed * 1000 + k for k in range(cfg.eval_episodes)]
    eps = list(rollout_seeds(run.pool[1:], lambda: make_env(run.task, run.protocol), policy, seeds, 1))
    return {
        "eval_success_any": float(np.mean([e.success_any for e in eps])),
        "eval_success_final": float(np.mean([e.success_final for e in eps])),
        "eval_return": float(np.mean([e.total_return for e in eps])),
        "eval_episodes": len(eps),
    }


class EpisodeLog:
    """metrics.csv, one row per online episode; an evaluation every eval_every env steps and at the last episode.
    Fed by `GymnasiumEnv` at each step (`on_step`), so every library's loop is logged alike."""

    def __init__(self, run: PeerRun, on_episode: Callable[[dict[str, Any]], None] | None) -> None:
        self.run, self.on_episode = run, on_episode
        self.policy: PeerPolicy | None = None  # what evaluations run: set once the library has built its actor
        self.fh = open(run.run_dir / "metrics.csv", "w", newline="")
        run.held.callback(self.fh.close)
        self.writer = csv.DictWriter(self.fh, fieldnames=["step", *COLUMNS], extrasaction="ignore")
        self.writer.writeheader()
        self.agent_steps = self.episode = 0
        self.ret, self.success, self.next_eval = 0.0, False, run.cfg.eval_every

    @property
    def env_steps(self) -> int:
        return self.agent_steps * self.run.spec.action_repeat

    def step(self, reward: float, success: bool, done: bool) -> None:
        self.agent_steps += 1
        self.ret += reward
        self.success |= success
        if not done:
            return
        self.episode += 1
        row: dict[str, Any] = {
            "env_step": self.env_steps,
            "episode": self.episode,
            "episode_return": self.ret,
            "episode_success": float(self.success),
        }
        if self.env_steps >= self.next_eval or self.episode == self.run.episodes:
            assert self.policy is not None
            row.update(evaluate_policy(self.run, self.policy))
            self.next_eval += self.run.cfg.eval_every
        row["elapsed_s"] = time.perf_counter() - self.run.t0
        self.writer.writerow({"step": self.env_steps, **row})
        self.fh.flush()
        self.ret, self.success = 0.0, False
        if self.on_episode is not None:
            self.on_episode(row)


def write_record(run: PeerRun, log: EpisodeLog, library: str, **extra: Any) -> None:
    """peer.json: what the peer is, its settings and sizes, its data and budget (what `dcwm evaluate` reads)."""
    spec, cfg = run.spec, run.cfg
    info = {
        "peer": run.name,
        "library": library,
        "env_id": run.task,
        "obs_dim": spec.obs_dim,
        "act_dim": spec.act_dim,
        "env": to_dict(run.protocol),
        "env_steps": log.env_steps,
        "episodes": log.episode,
        "seed": cfg.seed,
        "updates_per_step": cfg.updates_per_step,
        "offline_ratio": cfg.offline_ratio,
        **extra,
        "settings": to_plain(run.settings),
        "datasets": run.data.records,
        "seconds": time.perf_counter() - run.t0,
    }
    (run.run_dir / PEER_FILE).write_text(json.dumps(info, indent=1))


def _module(name: str) -> Any:
    """The peer's own module: its `finetune(run, on_episode)` and `load_policy(info, settings, weights, device)`."""
    return importlib.import_module(f"dcwm_pipeline.peers.{peer(name).module}")


def finetune_peer(
    name: str, cfg: FinetuneConfig, datasets: list[str], on_episode: Callable[[dict[str, Any]], None] | None = None
) -> dict[str, Any]:
    """Peer `name` fine-tuned from `datasets` for cfg.steps env steps; the run folder is claimed until it returns."""
    with ExitStack() as held:
        run = start_run(name, cfg, datasets, held)
        log = _module(name).finetune(run, on_episode)
        return {"run_dir": run.run_dir, "env_steps": log.env_steps, "episodes": log.episode}


def load_peer_policy(path: str | Path, device: str = "auto") -> tuple[PeerPolicy, dict[str, Any]]:
    """A peer run's policy (rebuilt from peer.json's settings by its peer's module, its weights from
    policy.safetensors) and its record."""
    info = read_peer_run(path)
    weights = Path(path) / WEIGHTS_FILE
    if not weights.is_file():
        raise DcwmError(f"{path} is a peer run without its weights ({WEIGHTS_FILE}): the run did not finish")
    settings = load_peer_config(info["peer"], info["settings"])
    act = _module(info["peer"]).load_policy(info, settings, weights, device)
    return PeerPolicy(act, info["peer"], str(path)), info
