"""RLPD (SAC with offline data in its replay, sampled half and half, a LayerNorm critic ensemble) on
Stable-Baselines3: fine-tune online from the given datasets for the finetune stage's budget, evaluate on the
seeds dcwm's fine-tuning evaluates on, and save the policy in its run folder, where `dcwm evaluate` reads it. The run's
folder, episode log and record are dcwm_pipeline.peers.run's, shared by every peer.

What it shares with `dcwm finetune` is read from the same FinetuneConfig, so both arms run one budget: `steps` (env
steps, whole episodes, as the online loop counts them), `seed`, `offline_ratio`, `updates_per_step`, `eval_every`,
`eval_episodes`, `device`, `env`; `overrides` are RLPD's settings over configs/peers/rlpd.yaml. No pretraining
phase (RLPD has none) and no resume: a killed run starts again.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from dcwm_pipeline.envs.gymnasium_env import GymnasiumEnv
from dcwm_pipeline.peers import WEIGHTS_FILE
from dcwm_pipeline.peers.config import RLPDConfig
from dcwm_pipeline.peers.run import EpisodeLog, PeerPolicy, PeerRun, write_record


def _policy_kwargs(cfg: RLPDConfig) -> dict[str, Any]:
    hidden = [int(h) for h in cfg.hidden_dims]
    return {
        "net_arch": {"pi": hidden, "qf": hidden},
        "n_critics": cfg.n_critics,
        "n_min_critics": cfg.n_min_critics,
        "critic_layer_norm": cfg.critic_layer_norm,
        "share_features_extractor": False,
    }


def _acting(sb3_policy: Any) -> Callable[[np.ndarray], np.ndarray]:
    """The SAC actor's mean action."""
    import torch as th

    def act(observation: np.ndarray) -> np.ndarray:
        with th.no_grad():
            obs = th.as_tensor(observation[None], device=sb3_policy.device)
            return sb3_policy._predict(obs, deterministic=True).cpu().numpy()[0]

    return act


def finetune(run: PeerRun, on_episode: Callable[[dict[str, Any]], None] | None) -> EpisodeLog:
    """SAC with RLPD's pieces for the run's whole episodes; policy.safetensors written when done."""
    import stable_baselines3
    from safetensors.torch import save_file
    from stable_baselines3 import SAC

    from dcwm_pipeline.peers.sb3_parts import RLPDPolicy, SymmetricReplayBuffer, offline_transitions
    from dcwm_pipeline.training.online import online_seed

    cfg, peer_cfg, spec = run.cfg, run.settings, run.spec
    offline = offline_transitions(run.data.episodes)
    log = EpisodeLog(run, on_episode)
    model = SAC(
        RLPDPolicy,
        GymnasiumEnv(run.pool[0], lambda i: online_seed(cfg.seed, i), log.step),
        learning_rate=peer_cfg.learning_rate,
        buffer_size=run.agent_steps + 1,
        learning_starts=peer_cfg.learning_starts,
        batch_size=peer_cfg.batch_size,
        tau=peer_cfg.tau,
        gamma=peer_cfg.gamma,
        train_freq=1,
        gradient_steps=cfg.updates_per_step,
        replay_buffer_class=SymmetricReplayBuffer,
        replay_buffer_kwargs={"offline": offline, "offline_ratio": cfg.offline_ratio, "seed": cfg.seed},
        ent_coef=f"auto_{peer_cfg.init_temperature}",
        target_entropy=peer_cfg.target_entropy_per_action_dim * spec.act_dim,
        policy_kwargs=_policy_kwargs(peer_cfg),
        seed=cfg.seed,
        device=cfg.device,
        verbose=0,
    )
    # SB3 runs its actor in eval mode while it collects, which is when the episode log evaluates
    log.policy = PeerPolicy(_acting(model.policy), "rlpd", str(run.run_dir))
    model.learn(total_timesteps=run.agent_steps, progress_bar=False)
    save_file(
        {k: v.detach().cpu().contiguous() for k, v in model.policy.state_dict().items()},
        str(run.run_dir / WEIGHTS_FILE),
    )
    write_record(
        run, log, f"stable-baselines3 {stable_baselines3.__version__}", offline_transitions=len(offline["observations"])
    )
    return log


def load_policy(
    info: dict[str, Any], cfg: RLPDConfig, weights: Path, device: str
) -> Callable[[np.ndarray], np.ndarray]:
    """The SAC actor rebuilt from the run's settings and sizes, its weights loaded."""
    import gymnasium as gym
    from safetensors.torch import load_file

    from dcwm_pipeline.peers.sb3_parts import RLPDPolicy

    obs_space = gym.spaces.Box(-np.inf, np.inf, (int(info["obs_dim"]),), np.float32)
    act_space = gym.spaces.Box(-1.0, 1.0, (int(info["act_dim"]),), np.float32)
    policy = RLPDPolicy(obs_space, act_space, lambda _: cfg.learning_rate, **_policy_kwargs(cfg))
    policy.load_state_dict(load_file(str(weights)))
    if device != "auto":
        policy.to(device)
    policy.set_training_mode(False)
    return _acting(policy)
