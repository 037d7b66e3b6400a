from dataclasses import dataclass, replace

import numpy as np
import pytest
import torch

from dcwm_pipeline.agent import DCWMAgent, act_modes, agent_config
from dcwm_pipeline.agent.planners import PLANNERS, MPPIPlanner, PlannerConfig, PlannerEntry
from dcwm_pipeline.config import setting
from dcwm_pipeline.errors import DcwmError
from dcwm_pipeline.training.online import check_act

TARGETS = torch.tensor([[0.6, -0.5, 0.3], [-0.7, 0.2, 0.9], [0.1, 0.8, -0.4]])  # best action at each step
GOAL = TARGETS[0]


class StepTargets:
    """Analytic latent model with a known optimum: the feature carries the step index h, r = -‖a − T[h]‖²,
    Q = 0. The best 3-step plan is a_h = T[h] exactly, with J* = 0."""

    def encode(self, obs):
        return obs

    def features(self, codes):
        return codes

    def next_features(self, feat, action):
        return feat + 1.0

    def planning_model(self, precision):
        return self

    def predict_reward(self, feat, action, next_feat):
        h = feat[:, 0].long().clamp(0, len(TARGETS) - 1)
        return -((action - TARGETS[h]) ** 2).sum(-1)

    def q(self, feat, action, heads=None):
        return torch.zeros(1, feat.shape[0])

    def pi(self, feat):
        return torch.zeros(feat.shape[0], 3)

    def prior_action(self, obs, feat):
        return self.pi(feat)


CFG = agent_config(
    dict(
        mppi_horizon=3,
        iterations=6,
        num_samples=256,
        num_pi_trajs=8,
        num_elites=32,
        plan_discount=1.0,
        temperature=0.5,
        mppi_action="mean",
    )
)


def cfg_with(**changes):
    """CFG with other settings, agent or planner keys alike."""
    ours = {k: changes.pop(k) for k in list(changes) if k in {f for f in CFG.planner.__dataclass_fields__}}
    return replace(CFG, planner=replace(CFG.planner, **ours), **changes)


def test_mppi_finds_the_known_optimum_far_better_than_random_shooting():
    planner = MPPIPlanner(StepTargets(), CFG, act_dim=3, generator=torch.Generator().manual_seed(0))
    x0 = torch.zeros(1, 3)
    first = planner.plan(x0)[0]
    plan = planner._mean  # the refined mean sequence [1, H, A]
    j_star = float(planner.value(x0, TARGETS[None], None))
    j_mppi = float(planner.value(x0, plan, None))
    g = torch.Generator().manual_seed(1)
    budget = CFG.planner.iterations * (CFG.planner.num_samples + CFG.planner.num_pi_trajs)
    random_plans = torch.rand(budget, 3, 3, generator=g) * 2 - 1
    j_random = float(planner.value(x0.expand(budget, 3), random_plans, None).max())
    assert j_star == 0.0
    assert j_mppi > j_star - 0.02, (j_mppi, j_star)
    assert (j_star - j_mppi) < 0.2 * (j_star - j_random), (j_star, j_mppi, j_random)
    torch.testing.assert_close(first[0], GOAL, atol=0.1, rtol=0)


def test_mppi_is_batched_over_environments_and_warm_starts_by_shifting():
    planner = MPPIPlanner(StepTargets(), CFG, act_dim=3, generator=torch.Generator().manual_seed(0))
    obs = torch.tensor([[0.0, 0, 0], [1.0, 0, 0]])  # the second env is one step further along
    actions = planner.plan(obs)[0]
    assert actions.shape == (2, 3)
    torch.testing.assert_close(actions, TARGETS[:2], atol=0.1, rtol=0)
    previous = planner._mean.clone()
    planner.cfg = cfg_with(iterations=1, max_std=1e-3, min_std=1e-4, num_pi_trajs=0).planner
    planner.plan(obs)[0]
    torch.testing.assert_close(planner._mean[:, :-1], previous[:, 1:], atol=0.01, rtol=0)
    planner.reset()
    assert planner._mean is None


def test_exploration_adds_noise_and_stays_in_bounds():
    planner = MPPIPlanner(StepTargets(), CFG, act_dim=3, generator=torch.Generator().manual_seed(0))
    a = torch.stack([planner.plan(torch.zeros(1, 3), explore_std=0.5)[0][0] for _ in range(20)])
    assert a.abs().max() <= 1.0 and a.std(0).min() > 0.05


def test_trust_radius_keeps_every_candidate_near_the_prior_policy():
    """The optimum T lies far from the prior policy (π = 0); with a radius of 0.2 the plan goes as far
    towards T as the box allows and no further, in every step and dimension."""
    cfg = cfg_with(mppi_trust_radius=0.2)
    planner = MPPIPlanner(StepTargets(), cfg, act_dim=3, generator=torch.Generator().manual_seed(0))
    seen = []
    value = planner.value
    planner.value = lambda feat, actions, heads, step=None: (
        seen.append(actions.clone()),
        value(feat, actions, heads, step),
    )[1]
    first = planner.plan(torch.zeros(1, 3))[0]
    assert max(float(a.abs().max()) for a in seen) <= 0.2 + 1e-6
    torch.testing.assert_close(planner._mean[0], TARGETS.clamp(-0.2, 0.2), atol=0.08, rtol=0)
    torch.testing.assert_close(first[0], GOAL.clamp(-0.2, 0.2), atol=0.08, rtol=0)


class ConstantReward(StepTargets):
    """r = 1 at every step and Q = 10, so J = Σₕ ρʰ + ρᴴ·10 tells which discount the planner used."""

    def predict_reward(self, feat, action, next_feat):
        return torch.ones(feat.shape[0])

    def q(self, feat, action, heads=None):
        return torch.full((2, feat.shape[0]), 10.0)


def test_planner_discounts_with_plan_discount_not_gamma():
    for rho in (0.9, 0.5):
        cfg = cfg_with(plan_discount=rho, gamma=0.99)
        planner = MPPIPlanner(ConstantReward(), cfg, act_dim=3, generator=torch.Generator().manual_seed(0))
        j = float(planner.value(torch.zeros(1, 3), torch.zeros(1, 3, 3), None))
        assert abs(j - (1 + rho + rho**2 + 10 * rho**3)) < 1e-5, (rho, j)


def test_sample_mode_acts_with_an_elite_and_mean_mode_with_the_weighted_mean():
    """As published (mppi_action sample), the action taken is the first action of one scored candidate."""
    cfg = cfg_with(mppi_action="sample")
    planner = MPPIPlanner(StepTargets(), cfg, act_dim=3, generator=torch.Generator().manual_seed(0))
    seen = []
    value = planner.value
    planner.value = lambda feat, actions, heads, step=None: (
        seen.append(actions[:, 0].clone()),
        value(feat, actions, heads, step),
    )[1]
    first = planner.plan(torch.zeros(1, 3))[0][0]
    candidates = torch.cat([seen[0], seen[-1]])  # the prior trajectories (scored once) and the last round's samples
    assert (candidates - first).abs().sum(-1).min() < 1e-6  # one of them, exactly
    torch.testing.assert_close(first, GOAL, atol=0.15, rtol=0)
    mean_planner = MPPIPlanner(StepTargets(), CFG, act_dim=3, generator=torch.Generator().manual_seed(0))
    torch.testing.assert_close(mean_planner.plan(torch.zeros(1, 3))[0][0], mean_planner._mean[0, 0].clamp(-1, 1))


def test_the_first_prior_action_comes_from_prior_action_at_the_real_observation():
    """Within a tiny trust radius, the plan's first action is the model's `prior_action`, not π of the codes."""

    class ObsPrior(StepTargets):
        def prior_action(self, obs, feat):
            return torch.full((obs.shape[0], 3), 0.5)

    cfg = cfg_with(mppi_mean_init="policy", mppi_trust_radius=1e-4)
    planner = MPPIPlanner(ObsPrior(), cfg, act_dim=3, generator=torch.Generator().manual_seed(0))
    a = planner.plan(torch.zeros(2, 3))[0]
    torch.testing.assert_close(a, torch.full((2, 3), 0.5), atol=2e-4, rtol=0)


def test_recording_a_plan_keeps_it_without_changing_the_action():
    cfg = cfg_with(mppi_trust_radius=0.1, mppi_mean_init="policy")
    plain = MPPIPlanner(StepTargets(), cfg, act_dim=3, generator=torch.Generator().manual_seed(0))
    kept = MPPIPlanner(StepTargets(), cfg, act_dim=3, generator=torch.Generator().manual_seed(0))
    obs = torch.zeros(2, 3)
    (a_plain, none), (a_kept, rec) = plain.plan(obs), kept.plan(obs, record=True)
    torch.testing.assert_close(a_plain, a_kept, atol=0, rtol=0)
    assert none is None  # off on the normal path
    torch.testing.assert_close(rec.chosen, a_kept)
    # best first
    assert rec.elite_returns.shape == (2, cfg.planner.num_elites) and (rec.elite_returns.diff(dim=1) <= 0).all()
    torch.testing.assert_close(rec.trust_high - rec.trust_low, torch.full((2, 3), 0.2))  # the prior is 0: a box of ±0.1
    assert (rec.elite_std >= 0).all() and ((rec.trust_low <= rec.chosen) & (rec.chosen <= rec.trust_high)).all()


# ---- a second planner, registered from outside the package: what adding one takes ------------------------------
@dataclass(frozen=True)
class RandomShootingConfig(PlannerConfig):
    name: str = "random-shooting"
    rs_horizon: int = setting(3, low=1, high=100)
    rs_samples: int = setting(256, low=1, high=65536)


class RandomShooting:
    """Uniform action sequences scored by the model (rewards, then the critic's value); the best one's first action."""

    def __init__(self, model, agent_cfg, act_dim, generator):
        self.model, self.cfg, self.act_dim, self.generator = model, agent_cfg.planner, act_dim, generator

    def reset(self):
        pass

    def seed_environments(self, seeds):
        pass

    @torch.no_grad()
    def plan(self, obs, explore_std=0.0, record=False):
        E, H, N, A = obs.shape[0], self.cfg.rs_horizon, self.cfg.rs_samples, self.act_dim
        actions = torch.rand(E * N, H, A, generator=self.generator) * 2 - 1
        feat = self.model.features(self.model.encode(obs)).repeat_interleave(N, 0)
        value = torch.zeros(E * N)
        for h in range(H):
            nxt = self.model.next_features(feat, actions[:, h])
            value, feat = value + self.model.predict_reward(feat, actions[:, h], nxt), nxt
        value = (value + self.model.q(feat, self.model.pi(feat)).mean(0)).view(E, N)
        best = actions.view(E, N, H, A)[torch.arange(E), value.argmax(1), 0]
        return (best + explore_std * torch.randn(best.shape, generator=self.generator)).clamp(-1, 1), None


@pytest.fixture
def random_shooting(monkeypatch):
    monkeypatch.setitem(PLANNERS, "random-shooting", PlannerEntry(RandomShootingConfig, RandomShooting))


def test_a_registered_planner_is_named_by_config_acts_saves_and_loads(random_shooting, tmp_path):
    planner = RandomShooting(
        StepTargets(),
        agent_config({"planner": "random-shooting", "rs_samples": 4096}),
        3,
        torch.Generator().manual_seed(0),
    )
    torch.testing.assert_close(planner.plan(torch.zeros(1, 3))[0][0], GOAL, atol=0.35, rtol=0)  # the optimum, roughly
    cfg = agent_config({"latent_dim": 8, "mlp_dim": 32, "enc_dim": 32, "planner": "random-shooting", "rs_samples": 16})
    assert cfg.planner == RandomShootingConfig(rs_samples=16)
    with pytest.raises(DcwmError, match="num_samples"):  # MPPI's keys are not this planner's
        agent_config({"planner": "random-shooting", "num_samples": 16})
    assert "random-shooting" in act_modes()
    check_act("random-shooting")
    agent = DCWMAgent(6, 3, cfg, "cpu", seed=0)
    assert isinstance(agent.planner, RandomShooting) and agent.act(np.zeros(6, np.float32)).shape == (3,)
    agent.set_planner(rs_horizon=2)
    loaded = DCWMAgent.load(agent.save(tmp_path, 1, "mw/reach-v3"), "cpu")
    assert isinstance(loaded.planner, RandomShooting) and loaded.cfg.planner == RandomShootingConfig(
        rs_horizon=2, rs_samples=16
    )


def test_a_registered_planner_trains_from_the_cli_over_a_preset_written_for_mppi(random_shooting, tmp_path):
    """`--set planner=random-shooting --set rs_samples=…`: the preset's MPPI keys are not this planner's and stay
    out."""
    from dcwm_pipeline.agent import load_agent_config
    from dcwm_pipeline.channels import parse_channel

    given = parse_channel("--set", ["planner=random-shooting", "rs_samples=8"], "pretrain")
    cfg = load_agent_config("tiny", given, recipe="paper")
    assert cfg.planner == RandomShootingConfig(rs_samples=8) and cfg.latent_dim == 8
    with pytest.raises(DcwmError, match="num_samples"):  # given explicitly, another planner's key is still refused
        load_agent_config("tiny", {**given, "num_samples": 4}, recipe="paper")


class DisputedReward(StepTargets):
    """r = a₀ (the first action dimension, so +1 is best), but the critic's heads disagree by |a₀ + 1| · 0.5 at every
    step: the higher the reward, the less the ensemble agrees."""

    def predict_reward(self, feat, action, next_feat):
        return action[:, 0]

    def q(self, feat, action, heads=None):
        spread = 0.5 * (action[:, 0] + 1.0)
        return torch.stack([spread, -spread])  # std over the two heads grows with a₀; their mean is 0


def test_uncertainty_cost_steers_plans_away_from_where_the_critics_disagree():
    """FOWM's penalty: without it MPPI takes the highest reward (a₀ = 1); with cost 2 each unit of a₀ costs more
    in disagreement (std = 0.71 · (a₀ + 1)) than it earns, so the plan goes to a₀ = −1; J is lowered by exactly
    cost · Σ ρʰ std of every step's heads and the end's."""
    chosen = {}
    for cost in (0.0, 2.0):
        cfg = cfg_with(uncertainty_cost=cost, plan_discount=0.5)
        planner = MPPIPlanner(DisputedReward(), cfg, act_dim=3, generator=torch.Generator().manual_seed(0))
        chosen[cost] = float(planner.plan(torch.zeros(1, 3))[0][0, 0])
        a = torch.zeros(1, 3, 3)  # a₀ = 0 everywhere: std of (0.5, −0.5) = 0.707 at each of 3 steps and at the end
        expected = -cost * 0.5**0.5 * (1 + 0.5 + 0.25 + 0.125)
        assert float(planner.value(torch.zeros(1, 3), a, None)) == pytest.approx(expected, abs=1e-5)
    assert chosen[0.0] > 0.9 and chosen[2.0] < -0.9, chosen
