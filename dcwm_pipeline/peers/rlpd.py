"""RLPD (SAC with offline data in its replay, sampled half and half, a LayerNorm critic ensemble) on
Stable-Baselines3: fine-tune online from the given datasets for the finetune stage's budget, evaluate on the
seeds dcwm's fine-tuning evaluates on, and save the policy in its run folder, where `dcwm evaluate` reads it.

What it shares with `dcwm finetune` is read from the same FinetuneConfig, so both arms run one budget: `steps` (env
steps, whole episodes, as the online loop counts them), `seed`, `offline_ratio`, `updates_per_step`, `eval_every`,
`eval_episodes`, `device`, `env`; `overrides` are RLPD's settings over configs/peers/rlpd.yaml. No pretraining
phase (RLPD has none) and no resume: a killed run starts again.
"""

from __future__ import annotations

import csv
import json
import math
import time
from collections.abc import Callable
from contextlib import ExitStack
from pathlib import Path
from typing import Any

import numpy as np

from dcwm_pipeline import run_folder
from dcwm_pipeline.config import to_dict
from dcwm_pipeline.data.sources import load_datasets
from dcwm_pipeline.envs import load_env_config, make_env, parse_env_id
from dcwm_pipeline.errors import DcwmError
from dcwm_pipeline.peers import PEER_FILE, WEIGHTS_FILE, read_peer_run
from dcwm_pipeline.peers.config import RLPDConfig, load_peer_config, to_plain
from dcwm_pipeline.rollout import rollout_seeds
from dcwm_pipeline.settings import EVAL_SEED_BASE, FinetuneConfig

COLUMNS = ["env_step", "episode", "episode_return", "episode_success", "eval_success_any", "eval_success_final",
           "eval_return", "eval_episodes", "elapsed_s"]  # metrics.csv: the eval_* columns as dcwm finetune's


def _policy_kwargs(cfg: RLPDConfig) -> dict[str, Any]:
    hidden = [int(h) for h in cfg.hidden_dims]
    return {"net_arch": {"pi": hidden, "qf": hidden}, "n_critics": cfg.n_critics, "n_min_critics": cfg.n_min_critics,
            "critic_layer_norm": cfg.critic_layer_norm, "share_features_extractor": False}


class PeerPolicy:
    """A trained peer acting deterministically (the actor's mean action), as dcwm's policies act in `rollout`."""

    def __init__(self, sb3_policy: Any, name: str, source: str = "") -> None:
        self.policy, self.name, self.source = sb3_policy, name, source

    def reset(self, seed: int) -> None:  # deterministic: nothing to reseed
        pass

    def act(self, observation: np.ndarray) -> np.ndarray:
        import torch as th

        with th.no_grad():
            obs = th.as_tensor(np.asarray(observation, np.float32)[None], device=self.policy.device)
            return self.policy._predict(obs, deterministic=True).cpu().numpy()[0].astype(np.float32)

    def describe(self) -> dict[str, Any]:
        return {"policy": self.name, "checkpoint": self.source}


def _evaluate(policy: PeerPolicy, pool: list[Any], task: str, protocol: Any, seed: int, episodes: int) -> dict[str, float]:
    """The seeds finetune's in-loop evaluations use: EVAL_SEED_BASE + seed·1000 + k."""
    seeds = [EVAL_SEED_BASE + seed * 1000 + k for k in range(episodes)]
    eps = list(rollout_seeds(pool, lambda: make_env(task, protocol), policy, seeds, 1))
    return {"eval_success_any": float(np.mean([e.success_any for e in eps])),
            "eval_success_final": float(np.mean([e.success_final for e in eps])),
            "eval_return": float(np.mean([e.total_return for e in eps])), "eval_episodes": len(eps)}


def finetune_rlpd(cfg: FinetuneConfig, datasets: list[str], on_episode: Callable[[dict[str, Any]], None] | None = None
                  ) -> dict[str, Any]:
    """RLPD from `datasets` (read through dcwm's readers: any format `load_datasets` reads) for cfg.steps env steps.
    The run folder is claimed until it returns."""
    with ExitStack() as held:
        return _finetune_rlpd(cfg, datasets, on_episode, held)


def _finetune_rlpd(cfg: FinetuneConfig, datasets: list[str], on_episode: Callable[[dict[str, Any]], None] | None,
                   held: ExitStack) -> dict[str, Any]:
    from stable_baselines3 import SAC
    from stable_baselines3.common.callbacks import BaseCallback

    from dcwm_pipeline.peers.sb3_parts import GymEnv, RLPDPolicy, SymmetricReplayBuffer, offline_transitions
    from dcwm_pipeline.training.online import online_seed

    peer_cfg = load_peer_config("rlpd", cfg.overrides)
    prefix, name = parse_env_id(cfg.task)
    task = f"{prefix}/{name}"
    if not datasets:
        raise DcwmError("the rlpd peer learns from offline data: give its datasets (a sweep's collect stage)")
    data = load_datasets(list(datasets), expect_env=task)
    protocol = load_env_config(prefix, cfg.env)
    run_dir = run_folder.run_dir(cfg.out, "finetune", task, "rlpd", cfg.seed)
    run_folder.prepare_run_dir(run_dir, False, cfg.overwrite, lambda _: None, "finetune", held)
    env = make_env(task, protocol)
    pool = [env, make_env(task, protocol)]  # the online env, and the evaluations' own
    spec = env.spec
    episodes = math.ceil(cfg.steps / (spec.episode_length * spec.action_repeat))  # whole episodes, as `finetune` runs
    offline = offline_transitions(data.episodes)
    model = SAC(RLPDPolicy, GymEnv(env, lambda i: online_seed(cfg.seed, i)), learning_rate=peer_cfg.learning_rate,
                buffer_size=episodes * spec.episode_length + 1, learning_starts=peer_cfg.learning_starts,
                batch_size=peer_cfg.batch_size, tau=peer_cfg.tau, gamma=peer_cfg.gamma, train_freq=1,
                gradient_steps=cfg.updates_per_step, replay_buffer_class=SymmetricReplayBuffer,
                replay_buffer_kwargs={"offline": offline, "offline_ratio": cfg.offline_ratio, "seed": cfg.seed},
                ent_coef=f"auto_{peer_cfg.init_temperature}",
                target_entropy=peer_cfg.target_entropy_per_action_dim * spec.act_dim,
                policy_kwargs=_policy_kwargs(peer_cfg), seed=cfg.seed, device=cfg.device, verbose=0)
    policy = PeerPolicy(model.policy, "rlpd", str(run_dir))
    t0 = time.perf_counter()
    fh = open(run_dir / "metrics.csv", "w", newline="")
    writer = csv.DictWriter(fh, fieldnames=["step", *COLUMNS], extrasaction="ignore")
    writer.writeheader()
    state = {"episode": 0, "return": 0.0, "success": False, "next_eval": cfg.eval_every}

    class EpisodeEnd(BaseCallback):
        """At each episode's end: its row, and an evaluation every eval_every env steps and at the last step."""

        def _on_step(self) -> bool:
            state["return"] += float(self.locals["rewards"][0])
            state["success"] |= bool(self.locals["infos"][0].get("success", False))
            if not self.locals["dones"][0]:
                return True
            state["episode"] += 1
            env_steps = self.num_timesteps * spec.action_repeat
            row: dict[str, Any] = {"env_step": env_steps, "episode": state["episode"], "episode_return": state["return"],
                                   "episode_success": float(state["success"])}
            if env_steps >= state["next_eval"] or state["episode"] == episodes:
                model.policy.set_training_mode(False)
                row.update(_evaluate(policy, pool[1:], task, protocol, cfg.seed, cfg.eval_episodes))
                state["next_eval"] += cfg.eval_every
            row["elapsed_s"] = time.perf_counter() - t0
            writer.writerow({"step": env_steps, **row})
            fh.flush()
            state["return"], state["success"] = 0.0, False
            if on_episode is not None:
                on_episode(row)
            return True

    try:
        model.learn(total_timesteps=episodes * spec.episode_length, callback=EpisodeEnd(), progress_bar=False)
    finally:
        fh.close()
        for made in pool:
            made.close()
    from safetensors.torch import save_file

    save_file({k: v.detach().cpu().contiguous() for k, v in model.policy.state_dict().items()}, str(run_dir / WEIGHTS_FILE))
    import stable_baselines3

    env_steps = model.num_timesteps * spec.action_repeat
    info = {"peer": "rlpd", "library": f"stable-baselines3 {stable_baselines3.__version__}", "env_id": task,
            "obs_dim": spec.obs_dim, "act_dim": spec.act_dim, "env": to_dict(protocol), "env_steps": env_steps,
            "episodes": state["episode"], "seed": cfg.seed, "updates_per_step": cfg.updates_per_step,
            "offline_ratio": cfg.offline_ratio, "offline_transitions": len(offline["observations"]),
            "settings": to_plain(peer_cfg), "datasets": data.records, "seconds": time.perf_counter() - t0}
    (run_dir / PEER_FILE).write_text(json.dumps(info, indent=1))
    return {"run_dir": run_dir, "env_steps": env_steps, "episodes": state["episode"]}


def load_peer_policy(path: str | Path, device: str = "auto") -> tuple[PeerPolicy, dict[str, Any]]:
    """A peer run's policy (rebuilt from peer.json's settings, its weights from policy.safetensors) and its record."""
    import gymnasium as gym
    from safetensors.torch import load_file

    from dcwm_pipeline.peers.sb3_parts import RLPDPolicy

    info = read_peer_run(path)
    cfg = load_peer_config(info["peer"], info["settings"])
    obs_space = gym.spaces.Box(-np.inf, np.inf, (int(info["obs_dim"]),), np.float32)
    act_space = gym.spaces.Box(-1.0, 1.0, (int(info["act_dim"]),), np.float32)
    policy = RLPDPolicy(obs_space, act_space, lambda _: cfg.learning_rate, **_policy_kwargs(cfg))
    weights = Path(path) / WEIGHTS_FILE
    if not weights.is_file():
        raise DcwmError(f"{path} is a peer run without its weights ({WEIGHTS_FILE}): the run did not finish")
    policy.load_state_dict(load_file(str(weights)))
    if device != "auto":
        policy.to(device)
    policy.set_training_mode(False)
    return PeerPolicy(policy, info["peer"], str(path)), info
