"""MPPI on expected codes (DC-MPC), batched over samples and over environments.

Each call: encode the observation, roll the prior policy out for `num_pi_trajs` trajectories (the first
noiseless, the rest with `policy_noise` so the deterministic actor contributes distinct candidates; the first
action from the model's `prior_action` at the real observation, the later ones from its codes), then
`iterations` rounds of: sample `num_samples` action sequences around the mean, score them with
J = Σₕ ρʰ R(ĉₕ, aₕ) + ρᴴ Q(ĉ_H, π(ĉ_H)) on expected codes (Q: mean of 2 random heads of the ensemble),
keep `num_elites`, and refit mean/std with weights exp(temperature·(J − max J)). The mean is warm-started
by shifting the previous plan one step. The action taken is an elite drawn by its score (`mppi_action`
sample, as published) or the weighted mean; ρ is `plan_discount`. Optionally (`mppi_trust_radius`) every candidate is
kept within a box around the prior policy's trajectory: a model learned offline can rank only actions its data supports;
and (`uncertainty_cost`, FOWM's) J is lowered where the critic ensemble disagrees."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import torch

from dcwm_pipeline.agent.planners.base import LatentModel, PlannerConfig, PlanRecord
from dcwm_pipeline.config import setting
from dcwm_pipeline.errors import DcwmError


@dataclass(frozen=True)
class MPPIConfig(PlannerConfig):
    """MPPI's settings. Defaults are the published (`paper`) values; a preset or recipe gives them flat."""

    name: str = "mppi"
    mppi_horizon: int = setting(3, low=1, high=1000, help="Planning horizon in agent steps.")
    iterations: int = setting(6, low=1, high=1000, help="Rounds of sample, score and refit per plan.")
    num_samples: int = setting(512, low=1, high=65536, help="Action sequences sampled around the mean each round.")
    num_pi_trajs: int = setting(
        24,
        low=0,
        high=65536,
        help=(
            "Trajectories of the prior policy among the candidates (the first noiseless, the rest with policy_noise)."
        ),
    )
    num_elites: int = setting(64, low=1, high=65536 * 2, help="Best candidates the mean and std are refitted to.")
    min_std: float = setting(0.05, low=0, high=100, help="Floor of the sampling std.")
    max_std: float = setting(2.0, low=0, high=100, help="Sampling std of the first round.")
    temperature: float = setting(
        0.5, low=0, high=1e6, low_open=True, help=("The elites' weights are exp(temperature · (J − max J)).")
    )
    plan_discount: float = setting(
        0.9,
        low=0,
        high=1,
        low_open=True,
        help=(
            "ρ: rewards and the terminal value of a plan are discounted with it (the reference's "
            "`_single_estimate_value`), not with the critic's γ: at horizon 3 the terminal Q weighs 0.73, not 0.97."
        ),
    )
    mppi_action: str = setting(
        "sample",
        choices=("sample", "mean"),
        help=(
            "The action taken: sample (an elite drawn by its score, as published: use_mppi_mean False) or mean (the "
            "score-weighted mean of the elites, which no elite may have proposed)."
        ),
    )
    mppi_mean_init: str = setting(
        "shift",
        choices=("shift", "policy"),
        help=(
            "Where each plan starts: shift (the previous plan shifted one step; zeros at an episode start, as "
            "published) or policy (the prior policy's trajectory, searched within mppi_init_std of it). A model "
            "learned from narrow offline data cannot rank actions far from that data, so planning from it needs the "
            "second."
        ),
    )
    mppi_init_std: float | None = setting(
        None,
        low=0,
        high=100,
        low_open=True,
        help=("With mppi_mean_init policy: the sampling std around the prior's trajectory; null: max_std."),
    )
    mppi_trust_radius: float | None = setting(
        None,
        low=0,
        high=100,
        low_open=True,
        help=(
            "A trust region: every sampled action stays within this distance (per dimension) of the prior policy's "
            "trajectory, so the planner only ranks actions the data supports (offline, cf. MBOP and LOOP's ARC); "
            "refits are convex combinations of samples, so they stay inside too. null: unconstrained, as published."
        ),
    )
    uncertainty_cost: float = setting(
        0.0,
        low=0,
        high=1e6,
        help=(
            "FOWM's test-time penalty (Feng et al., CoRL 2023): J less this times the std over the critic ensemble's "
            "heads of Q at every planned step and at the plan's end, discounted as J is, so plans avoid where the "
            "critics disagree (off the data). FOWM runs 1 on its xArm manipulation tasks, 20 on Hopper. 0: off "
            "(published)."
        ),
    )
    plan_precision: str = setting(
        "float32",
        choices=("auto", "float32", "bfloat16"),
        help=(
            "The matmuls of every head a plan runs: float32; bfloat16 (3–4x the fp32 GEMM rate on a CPU with AMX, and "
            "on recent GPUs; a `paper` plan in half the time); or auto: bfloat16 where the device multiplies it "
            "natively and the model is large enough for it to pay (`paper`, not `small`). float32 by default: bf16 "
            "ranks candidates almost alike but not alike enough to hold a reached goal (reach, one checkpoint, 20 "
            "unseen seeds: success_final 100 % in fp32, 40 % in bf16). Training is always float32."
        ),
    )

    def __post_init__(self) -> None:
        checks = [
            (self.mppi_trust_radius is None or self.mppi_trust_radius > 0, "mppi_trust_radius must be > 0 (or null)"),
            (
                self.num_pi_trajs >= 1 or (self.mppi_mean_init == "shift" and self.mppi_trust_radius is None),
                "mppi_mean_init=policy and mppi_trust_radius need num_pi_trajs ≥ 1",
            ),
            (self.num_elites <= self.num_samples + self.num_pi_trajs, "num_elites exceeds the number of trajectories"),
        ]
        for ok, message in checks:
            if not ok:
                raise DcwmError(f"agent config: {message}")
        super().__post_init__()


class MPPIPlanner:
    def __init__(self, model: LatentModel, agent_cfg: Any, act_dim: int, generator: torch.Generator) -> None:
        self.model, self.cfg, self.act_dim = model, agent_cfg.planner, act_dim
        self.num_q, self.policy_noise = agent_cfg.num_q, agent_cfg.policy_noise  # the critic's heads, the actor's noise
        self.generator = generator
        self._mean: torch.Tensor | None = None
        # One random stream per environment of a batched plan (`seed_environments`); None: `generator` for all.
        self.env_generators: list[torch.Generator] | None = None

    def reset(self) -> None:
        """Forget the warm start (call at every episode start)."""
        self._mean = None

    def seed_environments(self, seeds: list[int] | None) -> None:
        """Give each environment of the coming batched plans its own random stream, seeded as `generator` would be
        for that episode alone, so an episode planned beside others draws (and does) exactly what it would alone."""
        self.env_generators = (
            None
            if seeds is None
            else [torch.Generator(device=self.generator.device).manual_seed(int(s)) for s in seeds]
        )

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

    def value(
        self, feat: torch.Tensor, actions: torch.Tensor, heads: torch.Tensor | None, model: LatentModel | None = None
    ) -> torch.Tensor:
        """J of action sequences actions [B, H, A] from features feat [B, F] (`model`: the one to score with, e.g.
        the bf16 `planning_model`; default the planner's own)."""
        model, cost = model or self.model, self.cfg.uncertainty_cost
        G = torch.zeros(feat.shape[0], device=feat.device)
        discount = 1.0
        for h in range(actions.shape[1]):
            a = actions[:, h]
            if cost > 0:  # the whole ensemble's disagreement where the plan goes (FOWM's estimate_value)
                G = G - discount * cost * model.q(feat, a).std(0)
            next_feat = model.next_features(feat, a)
            G = G + discount * model.predict_reward(feat, a, next_feat)
            feat = next_feat
            discount *= self.cfg.plan_discount
        pi = model.pi(feat)
        G = G + discount * model.q(feat, pi, heads).mean(0)
        return G - discount * cost * model.q(feat, pi).std(0) if cost > 0 else G

    @torch.no_grad()
    def plan(
        self, obs: torch.Tensor, explore_std: float = 0.0, record: bool = False
    ) -> tuple[torch.Tensor, PlanRecord | None]:
        """obs [E, obs_dim] → first actions [E, A] (`explore_std` > 0 adds Gaussian exploration noise), and what the
        plan saw when `record`."""
        cfg, device = self.cfg, obs.device
        E, H, A, N, P, K = (
            obs.shape[0],
            cfg.mppi_horizon,
            self.act_dim,
            cfg.num_samples,
            cfg.num_pi_trajs,
            cfg.num_elites,
        )
        feat0 = self.model.features(self.model.encode(obs))
        scorer = self.model.planning_model(cfg.plan_precision)
        actions = torch.empty(E, N + P, H, A, device=device)
        if P:
            f = feat0.repeat_interleave(P, 0)
            noise_scale = torch.full((E, P, 1), self.policy_noise, device=device)
            noise_scale[:, 0] = 0.0
            for h in range(H):  # the first action from the prior policy at the real observation, then on codes
                a = (self.model.prior_action(obs, feat0).repeat_interleave(P, 0) if h == 0 else scorer.pi(f)).view(
                    E, P, A
                )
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
        heads = (
            torch.randperm(self.num_q, generator=self.generator, device=self.generator.device)[:2].to(device)
            if gens is None
            else torch.stack([torch.randperm(self.num_q, generator=g, device=g.device)[:2] for g in gens]).to(device)
        )
        if cfg.mppi_trust_radius is not None:  # the box around the prior policy's trajectory, within [-1, 1]
            prior = actions[:, N].unsqueeze(1)
            lo, hi = (prior - cfg.mppi_trust_radius).clamp(min=-1), (prior + cfg.mppi_trust_radius).clamp(max=1)
            mean = mean.clamp(lo[:, 0], hi[:, 0])
            actions[:, N:] = actions[:, N:].clamp(lo, hi)  # the noisy prior trajectories too
        # The prior trajectories stay fixed through the iterations, and so do their values: score them once.
        prior_value = (
            self.value(feat0.repeat_interleave(P, 0), actions[:, N:].reshape(E * P, H, A), heads, scorer).view(E, P)
            if P
            else feat0.new_zeros(E, 0)
        )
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
                pick = (
                    torch.multinomial(score.to(self.generator.device), 1, generator=self.generator)
                    .squeeze(1)
                    .to(device)
                )
            else:
                pick = torch.cat(
                    [torch.multinomial(score[e].to(g.device), 1, generator=g) for e, g in enumerate(gens)]
                ).to(device)
            chosen = elite_actions[torch.arange(E, device=device), pick, 0]
        if explore_std > 0:
            chosen = chosen + explore_std * self._randn(E, A, device=device)
        chosen = chosen.clamp(-1, 1)
        if not record:
            return chosen, None
        trust = cfg.mppi_trust_radius is not None
        return chosen, PlanRecord(
            chosen=chosen,
            prior=actions[:, N, 0] if P else None,
            elite_mean=mean[:, 0],
            elite_std=((w * (elite_actions - mean.unsqueeze(1)) ** 2).sum(1)).sqrt()[:, 0],
            elite_returns=elite_value,
            trust_low=lo[:, 0, 0] if trust else None,
            trust_high=hi[:, 0, 0] if trust else None,
        )
