"""MPPI on expected codes (DC-MPC), batched over samples and over environments.

Each call: encode the observation, roll the prior policy out for `num_pi_trajs` trajectories (the first
noiseless, the rest with `policy_noise` so the deterministic actor contributes distinct candidates; the first
action from the model's `prior_action` at the real observation, the later ones from its codes), then
`iterations` rounds of: sample `num_samples` action sequences around the mean, score them with
J = Σₕ ρʰ R(ĉₕ, aₕ) + ρᴴ Q(ĉ_H, π(ĉ_H)) on expected codes (Q: mean of 2 random heads of the ensemble),
keep `num_elites`, and refit mean/std with weights exp(temperature·(J − max J)). The mean is warm-started
by shifting the previous plan one step. The action taken is an elite drawn by its score (`mppi_action`
sample, as published) or the weighted mean; ρ is `plan_discount`. Optionally (`mppi_trust_radius`) every candidate is kept within a box
around the prior policy's trajectory: a model learned offline can rank only actions its data supports.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import torch

from dcwm_pipeline.model.config import AgentConfig


class LatentModel(Protocol):
    """What the planner needs of a model (the WorldModel, or an analytic toy model in tests)."""

    def encode(self, obs: torch.Tensor) -> torch.Tensor: ...
    def features(self, codes: torch.Tensor) -> torch.Tensor: ...
    def next_features(self, feat: torch.Tensor, action: torch.Tensor) -> torch.Tensor: ...
    def planning_model(self, precision: str) -> LatentModel: ...
    def predict_reward(self, feat: torch.Tensor, action: torch.Tensor, next_feat: torch.Tensor) -> torch.Tensor: ...
    def q(self, feat: torch.Tensor, action: torch.Tensor, heads: torch.Tensor | None = None) -> torch.Tensor: ...
    def pi(self, feat: torch.Tensor) -> torch.Tensor: ...
    def prior_action(self, obs: torch.Tensor, feat: torch.Tensor) -> torch.Tensor: ...


@dataclass(frozen=True)
class PlanRecord:
    """What one plan saw, for inspection (`MPPIPlanner.keep_last`): first-step actions and the last iteration's elites."""

    chosen: torch.Tensor  # [E, A] the action returned (after exploration noise)
    prior: torch.Tensor | None  # [E, A] the prior policy's first action (None without prior trajectories)
    elite_mean: torch.Tensor  # [E, A] the elites' score-weighted mean first action
    elite_std: torch.Tensor  # [E, A] the elites' score-weighted spread of the first action
    elite_returns: torch.Tensor  # [E, K] J of each elite, best first
    trust_low: torch.Tensor | None  # [E, A] the trust region's box on the first action (None: unconstrained)
    trust_high: torch.Tensor | None


class MPPIPlanner:
    def __init__(self, model: LatentModel, cfg: AgentConfig, act_dim: int, generator: torch.Generator) -> None:
        self.model, self.cfg, self.act_dim = model, cfg, act_dim
        self.generator = generator
        self._mean: torch.Tensor | None = None
        # One random stream per environment of a batched plan (`seed_environments`); None: `generator` for all.
        self.env_generators: list[torch.Generator] | None = None
        self.keep_last = False  # True: each plan leaves its PlanRecord in `last` (inspection; off on the normal path)
        self.last: PlanRecord | None = None

    def reset(self) -> None:
        """Forget the warm start (call at every episode start)."""
        self._mean = None

    def seed_environments(self, seeds: list[int] | None) -> None:
        """Give each environment of the coming batched plans its own random stream, seeded as `generator` would be
        for that episode alone, so an episode planned beside others draws (and does) exactly what it would alone."""
        self.env_generators = None if seeds is None else [
            torch.Generator(device=self.generator.device).manual_seed(int(s)) for s in seeds]

    def _randn(self, E: int, *shape: int, device: torch.device) -> torch.Tensor:
        """Normal noise [E, *shape]: environment e's rows from its own stream when there are streams per environment."""
        gens = self._streams(E)
        if gens is None:
            return torch.randn(E, *shape, generator=self.generator, device=self.generator.device).to(device)
        return torch.stack([torch.randn(*shape, generator=g, device=g.device) for g in gens]).to(device)

    def _streams(self, E: int) -> list[torch.Generator] | None:
        if self.env_generators is not None and len(self.env_generators) != E:
            raise ValueError(f"{len(self.env_generators)} environment streams for a batch of {E} observations")
        return self.env_generators

    def value(self, feat: torch.Tensor, actions: torch.Tensor, heads: torch.Tensor | None,
              model: LatentModel | None = None) -> torch.Tensor:
        """J of action sequences actions [B, H, A] from features feat [B, F] (`model`: the one to score with, e.g.
        the bf16 `planning_model`; default the planner's own)."""
        model = model or self.model
        G = torch.zeros(feat.shape[0], device=feat.device)
        discount = 1.0
        for h in range(actions.shape[1]):
            a = actions[:, h]
            next_feat = model.next_features(feat, a)
            G = G + discount * model.predict_reward(feat, a, next_feat)
            feat = next_feat
            discount *= self.cfg.plan_discount
        return G + discount * model.q(feat, model.pi(feat), heads).mean(0)

    @torch.no_grad()
    def plan(self, obs: torch.Tensor, explore_std: float = 0.0) -> torch.Tensor:
        """obs [E, obs_dim] → first actions [E, A]; `explore_std` > 0 adds Gaussian exploration noise."""
        cfg, device = self.cfg, obs.device
        E, H, A, N, P, K = obs.shape[0], cfg.mppi_horizon, self.act_dim, cfg.num_samples, cfg.num_pi_trajs, cfg.num_elites
        feat0 = self.model.features(self.model.encode(obs))
        scorer = self.model.planning_model(cfg.plan_precision)
        actions = torch.empty(E, N + P, H, A, device=device)
        if P:
            f = feat0.repeat_interleave(P, 0)
            noise_scale = torch.full((E, P, 1), cfg.policy_noise, device=device)
            noise_scale[:, 0] = 0.0
            for h in range(H):  # the first action from the prior policy at the real observation, then on codes
                a = (self.model.prior_action(obs, feat0).repeat_interleave(P, 0) if h == 0 else scorer.pi(f)).view(E, P, A)
                a = (a + noise_scale * self._randn(E, P, A, device=device)).clamp(-1, 1)
                actions[:, N:, h] = a
                if h < H - 1:
                    f = scorer.next_features(f, a.view(E * P, A))
        mean = torch.zeros(E, H, A, device=device)
        if cfg.mppi_mean_init == "policy":
            mean = actions[:, N].clone()  # the noiseless prior-policy trajectory
        elif self._mean is not None and self._mean.shape == mean.shape:
            mean[:, :-1] = self._mean[:, 1:]
        init_std = cfg.max_std if cfg.mppi_init_std is None else cfg.mppi_init_std
        std = torch.full((E, H, A), init_std, device=device)
        feat = feat0.repeat_interleave(N, 0)
        gens = self._streams(E)  # the critic heads of J: 2 random ones per plan, per environment with their own streams
        heads = (torch.randperm(cfg.num_q, generator=self.generator, device=self.generator.device)[:2].to(device) if gens is None
                 else torch.stack([torch.randperm(cfg.num_q, generator=g, device=g.device)[:2] for g in gens]).to(device))
        if cfg.mppi_trust_radius is not None:  # the box around the prior policy's trajectory, within [-1, 1]
            prior = actions[:, N].unsqueeze(1)
            lo, hi = (prior - cfg.mppi_trust_radius).clamp(min=-1), (prior + cfg.mppi_trust_radius).clamp(max=1)
            mean = mean.clamp(lo[:, 0], hi[:, 0])
            actions[:, N:] = actions[:, N:].clamp(lo, hi)  # the noisy prior trajectories too
        # The prior trajectories stay fixed through the iterations, and so do their values: score them once.
        prior_value = (self.value(feat0.repeat_interleave(P, 0), actions[:, N:].reshape(E * P, H, A), heads, scorer).view(E, P)
                       if P else feat0.new_zeros(E, 0))
        for _ in range(cfg.iterations):
            sample = mean.unsqueeze(1) + std.unsqueeze(1) * self._randn(E, N, H, A, device=device)
            if cfg.mppi_trust_radius is not None:
                sample = sample.clamp(lo, hi)
            actions[:, :N] = sample.clamp(-1, 1)
            value = self.value(feat, actions[:, :N].reshape(E * N, H, A), heads, scorer).view(E, N)
            value = torch.nan_to_num(torch.cat([value, prior_value], 1), nan=-1e9)
            elite_value, elite_idx = value.topk(K, dim=1)
            elite_actions = actions.gather(1, elite_idx[:, :, None, None].expand(E, K, H, A))
            score = torch.exp(cfg.temperature * (elite_value - elite_value.max(1, keepdim=True).values))
            score = score / score.sum(1, keepdim=True)
            w = score[:, :, None, None]
            mean = (w * elite_actions).sum(1)
            std = ((w * (elite_actions - mean.unsqueeze(1)) ** 2).sum(1)).sqrt().clamp(cfg.min_std, cfg.max_std)
        self._mean = mean
        if cfg.mppi_action == "mean":
            chosen = mean[:, 0]
        else:
            if gens is None:
                pick = torch.multinomial(score.to(self.generator.device), 1, generator=self.generator).squeeze(1).to(device)
            else:
                pick = torch.cat([torch.multinomial(score[e].to(g.device), 1, generator=g) for e, g in enumerate(gens)]).to(device)
            chosen = elite_actions[torch.arange(E, device=device), pick, 0]
        if explore_std > 0:
            chosen = chosen + explore_std * self._randn(E, A, device=device)
        chosen = chosen.clamp(-1, 1)
        if self.keep_last:
            trust = cfg.mppi_trust_radius is not None
            self.last = PlanRecord(chosen=chosen, prior=actions[:, N, 0] if P else None, elite_mean=mean[:, 0],
                                   elite_std=((w * (elite_actions - mean.unsqueeze(1)) ** 2).sum(1)).sqrt()[:, 0],
                                   elite_returns=elite_value, trust_low=lo[:, 0, 0] if trust else None,
                                   trust_high=hi[:, 0, 0] if trust else None)
        return chosen
