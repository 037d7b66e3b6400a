"""The pieces of RLPD's recipe that Stable-Baselines3's SAC lacks, and nothing else (docs/guide/sweep.md, "Peers"):

- `SymmetricReplayBuffer`: each batch drawn half from the offline data, half from the online replay (RLPD's
  symmetric sampling; the share is the finetune stage's `offline_ratio`).
- `LayerNormCriticEnsemble`: N critics with LayerNorm after each hidden layer; as the target network it answers
  with a random subset of M of them, whose min SB3 takes (REDQ); to the actor it answers with their mean, which SB3's
  min then leaves as it is (RLPD's actor maximises the ensemble mean, not its min).
- `RLPDPolicy`: SB3's SAC policy with that critic.

SB3 brings the rest: SAC's losses and entropy tuning, the actor, the online replay buffer, the update loop.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch as th
from stable_baselines3.common.buffers import ReplayBuffer
from stable_baselines3.common.policies import ContinuousCritic
from stable_baselines3.common.type_aliases import ReplayBufferSamples
from stable_baselines3.sac.policies import SACPolicy
from torch import nn

from dcwm_pipeline.data.episode import Episode


def offline_transitions(episodes: list[Episode]) -> dict[str, np.ndarray]:
    """Every step of the episodes as (obs, action, reward, next obs, done): done only where the episode terminated
    (a time limit is not an end of the task, as SB3's buffer treats an online timeout)."""
    return {
        "observations": np.concatenate([ep.observations[:-1] for ep in episodes]).astype(np.float32),
        "actions": np.concatenate([ep.actions for ep in episodes]).astype(np.float32),
        "rewards": np.concatenate([ep.rewards for ep in episodes]).astype(np.float32)[:, None],
        "next_observations": np.concatenate([ep.observations[1:] for ep in episodes]).astype(np.float32),
        "dones": np.concatenate([ep.terminations for ep in episodes]).astype(np.float32)[:, None],
    }


class SymmetricReplayBuffer(ReplayBuffer):
    """SB3's replay buffer of the online steps, each sample `offline_ratio` of it drawn from the offline data
    (all of it before the first online step), uniformly and with its own seeded generator."""

    def __init__(
        self, *args: Any, offline: dict[str, np.ndarray], offline_ratio: float, seed: int, **kwargs: Any
    ) -> None:
        super().__init__(*args, **kwargs)
        self.offline = {k: th.as_tensor(v, device=self.device) for k, v in offline.items()}
        self.offline_size = len(offline["observations"])
        self.offline_ratio = offline_ratio
        self._rng = np.random.default_rng(seed)

    def sample(self, batch_size: int, env: Any = None) -> ReplayBufferSamples:
        n_off = batch_size if self.size() == 0 else int(round(batch_size * self.offline_ratio))
        parts = []
        if n_off:
            idx = th.as_tensor(self._rng.integers(0, self.offline_size, n_off), device=self.device)
            o = self.offline
            parts.append(
                ReplayBufferSamples(
                    o["observations"][idx],
                    o["actions"][idx],
                    o["next_observations"][idx],
                    o["dones"][idx],
                    o["rewards"][idx],
                )
            )
        if batch_size - n_off:
            parts.append(super().sample(batch_size - n_off, env))
        if len(parts) == 1:
            return parts[0]
        return ReplayBufferSamples(
            *(
                th.cat([getattr(p, f) for p in parts])
                for f in ("observations", "actions", "next_observations", "dones", "rewards")
            )
        )


def layer_norm_mlp(in_dim: int, hidden: list[int], layer_norm: bool) -> nn.Sequential:
    """Linear → LayerNorm → ReLU per hidden layer, then a linear Q head (RLPD's MLP with use_layer_norm)."""
    layers: list[nn.Module] = []
    for size in hidden:
        layers += [nn.Linear(in_dim, size), *([nn.LayerNorm(size)] if layer_norm else []), nn.ReLU()]
        in_dim = size
    return nn.Sequential(*layers, nn.Linear(in_dim, 1))


class LayerNormCriticEnsemble(ContinuousCritic):
    """SB3's critic with RLPD's networks; `subset` (set on the target network only) answers with M random critics."""

    def __init__(self, *args: Any, critic_layer_norm: bool = True, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        in_dim = self.q_networks[0][0].in_features
        hidden = [m.out_features for m in self.q_networks[0] if isinstance(m, nn.Linear)][:-1]
        self.q_networks = []
        for idx in range(self.n_critics):
            q_net = layer_norm_mlp(in_dim, hidden, critic_layer_norm)
            self.add_module(f"qf{idx}", q_net)  # replaces SB3's plain MLP of that name
            self.q_networks.append(q_net)
        self.subset: int | None = None

    def forward(self, obs: th.Tensor, actions: th.Tensor) -> tuple[th.Tensor, ...]:
        with th.set_grad_enabled(not self.share_features_extractor):
            features = self.extract_features(obs, self.features_extractor)
        x = th.cat([features, actions], dim=1)
        if self.subset is not None:  # the target network: REDQ's min over a random subset (SB3 takes the min)
            pick = th.randperm(self.n_critics, device="cpu")[: self.subset].tolist()
            return tuple(self.q_networks[i](x) for i in pick)
        qs = tuple(q(x) for q in self.q_networks)
        if actions.requires_grad:  # the actor's loss (its actions carry its gradient): the ensemble mean
            return (th.stack(qs).mean(dim=0),)
        return qs


class RLPDPolicy(SACPolicy):
    """SAC's policy with the LayerNorm critic ensemble; its target answers with `n_min_critics` random critics."""

    def __init__(self, *args: Any, n_min_critics: int = 2, critic_layer_norm: bool = True, **kwargs: Any) -> None:
        self.n_min_critics, self.critic_layer_norm = n_min_critics, critic_layer_norm
        super().__init__(*args, **kwargs)

    def make_critic(self, features_extractor: Any = None) -> LayerNormCriticEnsemble:
        kwargs = self._update_features_extractor(self.critic_kwargs, features_extractor)
        return LayerNormCriticEnsemble(**kwargs, critic_layer_norm=self.critic_layer_norm).to(self.device)

    def _build(self, lr_schedule: Any) -> None:
        super()._build(lr_schedule)
        self.critic_target.subset = self.n_min_critics
