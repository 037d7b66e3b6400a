"""IQL and Cal-QL on d3rlpy 2.8.1: pretrain offline on the given datasets for `offline_steps` gradient steps
(d3rlpy's `fit`), then fine-tune online (`fit_online`) for the finetune stage's budget with the offline data kept,
evaluated on the seeds dcwm's fine-tuning evaluates on; the actor saved in the run folder, where `dcwm evaluate`
reads it. The folder, episode log and record are dcwm_pipeline.peers.run's, shared by every peer.

d3rlpy brings the algorithms, their replay buffers and both loops; dcwm writes only the data's conversion (dcwm
episodes → d3rlpy's MDPDataset) and the settings' translation. From FinetuneConfig, as rlpd: `steps`, `seed`,
`offline_ratio` (Cal-QL's mixed batches), `updates_per_step` (fit_online's n_updates), `eval_every`,
`eval_episodes`, `device`, `env`; `overrides` are the peer's settings over configs/peers/<peer>.yaml. No resume.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from dcwm_pipeline.data.episode import Episode
from dcwm_pipeline.envs.gymnasium_env import GymnasiumEnv
from dcwm_pipeline.peers import WEIGHTS_FILE
from dcwm_pipeline.peers.config import CalQLConfig, D3rlpyPeerConfig, IQLConfig
from dcwm_pipeline.peers.run import EpisodeLog, PeerPolicy, PeerRun, write_record


def _device(device: str) -> str:
    """dcwm's `device` as d3rlpy names one ("auto": the GPU where there is one)."""
    import torch as th

    if device == "auto":
        return "cuda:0" if th.cuda.is_available() else "cpu:0"
    return device if ":" in device else f"{device}:0"


def _algo(name: str, s: D3rlpyPeerConfig, device: str) -> Any:
    """The d3rlpy algorithm of these settings, created (not yet built) on `device`."""
    import d3rlpy

    def encoder(dims: tuple[int, ...]) -> Any:
        return d3rlpy.models.encoders.VectorEncoderFactory([int(h) for h in dims])

    common = {
        "actor_learning_rate": s.actor_learning_rate,
        "critic_learning_rate": s.critic_learning_rate,
        "actor_encoder_factory": encoder(s.actor_hidden_dims),
        "critic_encoder_factory": encoder(s.critic_hidden_dims),
        "batch_size": s.batch_size,
        "gamma": s.gamma,
        "tau": s.tau,
        "n_critics": s.n_critics,
    }
    if isinstance(s, IQLConfig):
        schedule = (
            d3rlpy.optimizers.CosineAnnealingLRFactory(T_max=s.offline_steps)
            if s.actor_cosine_decay and s.offline_steps
            else None
        )
        config = d3rlpy.algos.IQLConfig(
            **common,
            value_encoder_factory=encoder(s.critic_hidden_dims),
            actor_optim_factory=d3rlpy.optimizers.AdamFactory(lr_scheduler_factory=schedule),
            expectile=s.expectile,
            weight_temp=s.weight_temp,
            max_weight=s.max_weight,
        )
    elif isinstance(s, CalQLConfig):
        config = d3rlpy.algos.CalQLConfig(
            **common,
            temp_learning_rate=s.temp_learning_rate,
            alpha_learning_rate=s.alpha_learning_rate,
            initial_temperature=s.initial_temperature,
            initial_alpha=s.initial_alpha,
            alpha_threshold=s.alpha_threshold,
            conservative_weight=s.conservative_weight,
            n_action_samples=s.n_action_samples,
            max_q_backup=s.max_q_backup,
        )
    else:  # pragma: no cover - CONFIGS maps only these two to this module
        raise AssertionError(name)
    return config.create(device=_device(device))


def mdp_dataset(episodes: list[Episode]) -> Any:
    """dcwm episodes as d3rlpy's MDPDataset: each episode's steps, its end a termination or a timeout (d3rlpy then
    drops a timed-out episode's last transition, whose next observation it does not store, online as offline)."""
    import d3rlpy

    ends = [np.arange(ep.length) == ep.length - 1 for ep in episodes]
    terminal = np.concatenate([end & bool(ep.terminations[-1]) for end, ep in zip(ends, episodes)])
    timeout = np.concatenate([end & (not bool(ep.terminations[-1])) for end, ep in zip(ends, episodes)])
    return d3rlpy.dataset.MDPDataset(
        np.concatenate([ep.observations[:-1] for ep in episodes]).astype(np.float32),
        np.concatenate([ep.actions for ep in episodes]).astype(np.float32),
        np.concatenate([ep.rewards for ep in episodes]).astype(np.float32)[:, None],
        terminal.astype(np.float32),
        timeout.astype(np.float32),
        action_space=d3rlpy.ActionSpace.CONTINUOUS,
    )


def _acting(algo: Any) -> Callable[[np.ndarray], np.ndarray]:
    """The actor's mean action (d3rlpy's `predict`, in eval mode)."""
    return lambda observation: algo.predict(observation[None])[0]


def finetune(run: PeerRun, on_episode: Callable[[dict[str, Any]], None] | None) -> EpisodeLog:
    """Offline pretraining, then online fine-tuning for the run's whole episodes; policy.safetensors when done."""
    import d3rlpy
    from safetensors.torch import save_file

    from dcwm_pipeline.training.online import online_seed

    cfg, s = run.cfg, run.settings
    d3rlpy.seed(cfg.seed)
    dataset = mdp_dataset(run.data.episodes)
    algo = _algo(run.name, s, cfg.device)
    algo.build_with_dataset(dataset)
    quiet = {"logger_adapter": d3rlpy.logging.NoopAdapterFactory(), "show_progress": False, "with_timestamp": False}
    if s.offline_steps:
        algo.fit(dataset, n_steps=s.offline_steps, n_steps_per_epoch=s.offline_steps, **quiet)
    if isinstance(s, IQLConfig) and s.actor_cosine_decay:  # iql_finetune.py: the actor's rate back at its start
        actor_optim = algo.impl.modules.actor_optim
        for group in actor_optim.optim.param_groups:
            group["lr"] = s.actor_learning_rate
        actor_optim._lr_scheduler = None  # and held there online (the cosine would otherwise swing back up)
    log = EpisodeLog(run, on_episode)
    log.policy = PeerPolicy(_acting(algo), run.name, str(run.run_dir))
    env = GymnasiumEnv(run.pool[0], lambda i: online_seed(cfg.seed, i), log.step)
    offline_size = dataset.transition_count
    if s.mixed_batches:  # Cal-QL: each batch offline_ratio from the dataset, the rest from the online buffer
        online = d3rlpy.dataset.create_fifo_replay_buffer(run.agent_steps + 1, env=env)
        buffer = d3rlpy.dataset.MixedReplayBuffer(online, dataset, secondary_mix_ratio=cfg.offline_ratio)
        start = 1  # the online buffer holds its first transition after the second step
    else:  # IQL: the dataset's episodes seed the online buffer, sampled uniformly with the online steps
        buffer = d3rlpy.dataset.create_fifo_replay_buffer(
            offline_size + run.agent_steps + 1, episodes=dataset.episodes, env=env
        )
        start = 0
    algo.fit_online(
        env,
        buffer=buffer,
        n_steps=run.agent_steps,
        n_steps_per_epoch=run.agent_steps,
        update_interval=1,
        n_updates=cfg.updates_per_step,
        update_start_step=start,
        **quiet,
    )
    policy = algo.impl.modules.policy
    save_file(
        {k: v.detach().cpu().contiguous() for k, v in policy.state_dict().items()}, str(run.run_dir / WEIGHTS_FILE)
    )
    write_record(
        run, log, f"d3rlpy {d3rlpy.__version__}", offline_transitions=offline_size, offline_steps=s.offline_steps
    )
    return log


def load_policy(
    info: dict[str, Any], s: D3rlpyPeerConfig, weights: Path, device: str
) -> Callable[[np.ndarray], np.ndarray]:
    """The actor rebuilt from the run's settings and sizes, its weights loaded."""
    from safetensors.torch import load_file

    algo = _algo(info["peer"], s, device)
    algo.create_impl((int(info["obs_dim"]),), int(info["act_dim"]))
    policy = algo.impl.modules.policy
    policy.load_state_dict(load_file(str(weights), device=str(next(policy.parameters()).device)))
    return _acting(algo)
