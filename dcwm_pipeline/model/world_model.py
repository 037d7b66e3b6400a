"""The DCWM world model: encoder → FSQ codes, categorical dynamics over codes, reward, critics, prior policy.

Everything downstream of the encoder reads a latent *feature* vector built from codes by the chosen
encoding (`codebook`: the codes themselves; `onehot`: one-hot code indices; `label`: the index as a
scalar). Planning feeds *expected* features, E[c'] = Σᵢ pᵢ c⁽ⁱ⁾ under the predicted categorical.
"""

from __future__ import annotations

import copy

import torch
import torch.nn.functional as F
from torch import nn

from dcwm_pipeline.model.config import AgentConfig
from dcwm_pipeline.model.fsq import FSQ
from dcwm_pipeline.model.layers import EnsembleMLP, mlp


def fast_softmax(logits: torch.Tensor) -> torch.Tensor:
    """Softmax over a short last axis (15 codes), built from elementwise ops and one reduction.

    On the CPU, torch.softmax over rows of 15 runs ~3x slower than this (its kernel is tuned for long
    rows); subtracting the row max (amax, cheap) keeps it exact and stable.
    """
    e = torch.exp(logits - logits.amax(-1, keepdim=True))
    return e / e.sum(-1, keepdim=True)


def fast_log_softmax(logits: torch.Tensor) -> torch.Tensor:
    """log_softmax over a short last axis; same reason as `fast_softmax`."""
    shifted = logits - logits.amax(-1, keepdim=True)
    return shifted - torch.log(torch.exp(shifted).sum(-1, keepdim=True))


def code_cross_entropy(logits: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """Mean cross-entropy of logits [..., C] against integer targets [...]."""
    return -fast_log_softmax(logits).gather(-1, target.unsqueeze(-1)).mean()


class WorldModel(nn.Module):
    def __init__(self, obs_dim: int, act_dim: int, cfg: AgentConfig) -> None:
        super().__init__()
        self.cfg = cfg
        self.obs_dim, self.act_dim = obs_dim, act_dim
        d, b, C = cfg.latent_dim, cfg.code_channels, cfg.num_codes
        self.fsq = FSQ(cfg.fsq_levels)
        self.feature_dim = {"codebook": d * b, "onehot": d * C, "label": d}[cfg.encoding]
        hidden = [cfg.mlp_dim, cfg.mlp_dim]
        self.encoder = mlp(obs_dim, [cfg.enc_dim], d * b)
        self.dynamics = mlp(self.feature_dim + act_dim, hidden, d * C)
        self.reward = mlp(self.feature_dim + (act_dim if cfg.reward_input == "code_action" else 0), hidden, 1)
        self.critic = EnsembleMLP(cfg.num_q, self.feature_dim + act_dim, hidden, 1)
        self.actor = mlp(self.feature_dim, hidden, act_dim)
        self.obs_actor = mlp(obs_dim, hidden, act_dim) if cfg.prior_input == "obs" else None
        self.critic_target = copy.deepcopy(self.critic).requires_grad_(False)
        self.actor_target = copy.deepcopy(self.actor).requires_grad_(False)
        self.register_buffer("obs_mean", torch.zeros(obs_dim))
        self.register_buffer("obs_std", torch.ones(obs_dim))
        labels = (self.fsq.codes_to_indices(self.fsq.codebook).float() / (C - 1)) * 2 - 1
        self.register_buffer("code_labels", labels, persistent=False)

    # ---- codes and features -------------------------------------------------------------------------
    def encode(self, obs: torch.Tensor) -> torch.Tensor:
        """obs [..., obs_dim] → codes [..., d, b] on the FSQ grid (straight-through)."""
        z = self.encoder((obs - self.obs_mean) / self.obs_std)
        return self.fsq(z.unflatten(-1, (self.cfg.latent_dim, self.cfg.code_channels)))

    def features(self, codes: torch.Tensor) -> torch.Tensor:
        """codes [..., d, b] → features [..., F] by the configured encoding (gradients reach the codes)."""
        enc = self.cfg.encoding
        if enc == "codebook":
            return codes.flatten(-2)
        if enc == "label":
            digits = codes * self.fsq.half_width + self.fsq.half_width
            index = (digits * self.fsq.basis).sum(-1)
            return index / (self.cfg.num_codes - 1) * 2 - 1
        dist = ((codes.unsqueeze(-2) - self.fsq.codebook) ** 2).sum(-1)  # [..., d, C]
        soft = torch.softmax(-dist * 16.0, -1)
        hard = F.one_hot(self.fsq.codes_to_indices(codes), self.cfg.num_codes).to(codes.dtype)
        return (hard + soft - soft.detach()).flatten(-2)

    def expected_features(self, probs: torch.Tensor) -> torch.Tensor:
        """Features of the expected code under per-position code probabilities probs [..., d, C]."""
        enc = self.cfg.encoding
        if enc == "codebook":
            return (probs @ self.fsq.codebook).flatten(-2)
        if enc == "label":
            return probs @ self.code_labels
        return probs.flatten(-2)

    # ---- heads ------------------------------------------------------------------------------------
    def dynamics_logits(self, feat: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        out = self.dynamics(torch.cat([feat, action], -1))
        return out.unflatten(-1, (self.cfg.latent_dim, self.cfg.num_codes))

    def next_features(self, feat: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        """Expected next features: the planner's one-step model."""
        return self.expected_features(fast_softmax(self.dynamics_logits(feat, action)))

    def sample_codes(self, logits: torch.Tensor, generator: torch.Generator | None = None) -> torch.Tensor:
        """Straight-through Gumbel-softmax sample of next codes (training rollouts).

        Gumbel noise from uniforms (-log(-log u)) rather than torch's exponential_ sampler, ~5x faster on CPU.
        """
        u = torch.rand(logits.shape, generator=generator, device=logits.device).clamp_(1e-10, 1.0 - 1e-7)
        soft = fast_softmax((logits - torch.log(-torch.log(u))) / self.cfg.gumbel_tau)
        hard = (soft == soft.amax(-1, keepdim=True)).to(soft.dtype)
        return (hard - soft.detach() + soft) @ self.fsq.codebook

    def predict_reward(self, feat: torch.Tensor, action: torch.Tensor, next_feat: torch.Tensor) -> torch.Tensor:
        """Reward of the step feat --action--> next_feat.

        `code_action` (published) reads (c, a). `next_code` reads only the predicted next code, so an action
        is valued solely through its predicted consequence: on narrow offline data R(c, a) learns shortcuts
        such as "small actions come with high reward" (experts slow down at the goal), which MPPI exploits.
        """
        if self.cfg.reward_input == "code_action":
            return self.reward(torch.cat([feat, action], -1)).squeeze(-1)
        return self.reward(next_feat).squeeze(-1)

    def q(self, feat: torch.Tensor, action: torch.Tensor, heads: torch.Tensor | None = None, target: bool = False) -> torch.Tensor:
        """Q values [E, B] of the ensemble (or of `heads`)."""
        net = self.critic_target if target else self.critic
        return net(torch.cat([feat, action], -1), heads).squeeze(-1)

    def pi(self, feat: torch.Tensor, target: bool = False) -> torch.Tensor:
        return torch.tanh((self.actor_target if target else self.actor)(feat))

    def prior_action(self, obs: torch.Tensor, feat: torch.Tensor) -> torch.Tensor:
        """The prior policy's action at a real observation (`prior_input`): from obs itself, or from its features."""
        if self.obs_actor is None:
            return self.pi(feat)
        return torch.tanh(self.obs_actor((obs - self.obs_mean) / self.obs_std))

    @staticmethod
    @torch.no_grad()
    def soft_update(net: nn.Module, target: nn.Module, tau: float) -> None:
        """Polyak averaging of `target` towards `net` (TD3's target networks)."""
        torch._foreach_lerp_(list(target.parameters()), list(net.parameters()), tau)

    def set_obs_stats(self, mean: torch.Tensor, std: torch.Tensor) -> None:
        self.obs_mean.copy_(mean)
        self.obs_std.copy_(std.clamp_min(1e-3))
