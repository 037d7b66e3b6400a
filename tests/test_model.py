import numpy as np
import pytest
import torch
from conftest import TINY, toy_buffer

from dcwm_pipeline.agent import AgentConfig, DCWMAgent, agent_config, load_agent_config
from dcwm_pipeline.agent.model import FSQ
from dcwm_pipeline.agent.model.world_model import code_cross_entropy, fast_log_softmax, fast_softmax
from dcwm_pipeline.errors import DcwmError


@pytest.mark.parametrize("levels", [(5, 3), (8, 5, 5, 5), (4, 4)])
def test_fsq_codes_lie_on_the_grid_and_round_trip_through_indices(levels):
    fsq = FSQ(levels)
    codes = fsq(torch.randn(1000, len(levels)) * 3)
    for ch, level in enumerate(levels):
        allowed = torch.unique(fsq.codebook[:, ch])
        assert len(allowed) == level and codes[:, ch].abs().max() <= 1.0
        assert torch.isin(codes[:, ch], allowed).all()
    idx = fsq.codes_to_indices(codes)
    assert idx.min() >= 0 and idx.max() < np.prod(levels)
    torch.testing.assert_close(fsq.indices_to_codes(idx), codes)
    all_idx = torch.arange(fsq.num_codes)
    assert torch.equal(fsq.codes_to_indices(fsq.indices_to_codes(all_idx)), all_idx)
    # the squash reaches every level of every channel, hence (channels being independent) every code
    dense = torch.linspace(-6, 6, 4001)
    witnesses = []
    for ch, level in enumerate(levels):
        z = torch.zeros(len(dense), len(levels))
        z[:, ch] = dense
        values = fsq(z)[:, ch]
        assert len(torch.unique(values)) == level
        witnesses.append([float(dense[values == v][0]) for v in torch.unique(values)])
    import itertools

    grid = torch.tensor(list(itertools.product(*witnesses)))
    assert len(torch.unique(fsq.codes_to_indices(fsq(grid)))) == fsq.num_codes


def test_fsq_gradients_pass_straight_through_rounding():
    fsq = FSQ((5, 3))
    z = torch.randn(64, 2, requires_grad=True)
    fsq(z).sum().backward()
    assert z.grad is not None and (z.grad.abs() > 0).all()
    z2 = z.detach().clone().requires_grad_()
    (fsq.bound(z2) / fsq.half_width).sum().backward()
    torch.testing.assert_close(z.grad, z2.grad)  # identical to the gradient of the un-rounded path


def test_fast_softmax_and_cross_entropy_match_torch():
    x = torch.randn(7, 11, 15) * 10
    torch.testing.assert_close(fast_softmax(x), torch.softmax(x, -1))
    torch.testing.assert_close(fast_log_softmax(x), torch.log_softmax(x, -1))
    t = torch.randint(0, 15, (7, 11))
    torch.testing.assert_close(
        code_cross_entropy(x, t), torch.nn.functional.cross_entropy(x.reshape(-1, 15), t.reshape(-1))
    )


def test_presets_load_and_bad_settings_are_user_errors():
    paper = load_agent_config("paper")
    assert paper.latent_dim == 512 and paper.num_codes == 15 and paper.planner.num_samples == 512 and paper.num_q == 5
    small = load_agent_config("small", {"latent_dim": 32})
    assert small.preset == "small" and small.latent_dim == 32
    with pytest.raises(DcwmError, match="unknown preset"):
        load_agent_config("huge")
    with pytest.raises(DcwmError, match="encoding"):
        AgentConfig(encoding="words")
    with pytest.raises(DcwmError, match="unknown config key") as typo:
        load_agent_config("small", {"latentdim": 3})
    assert " is an " not in str(typo.value)  # a typo belongs nowhere
    with pytest.raises(
        DcwmError,
        match=r"max_env_steps is an environment protocol setting \(--env on collect, finetune and "
        r"evaluate, configs/env/\); known: actor_update_freq",
    ):
        load_agent_config("small", {"max_env_steps": 40})  # the unknown key named where it belongs, in the one line


@pytest.mark.parametrize(
    "overrides",
    [
        {},
        {"encoding": "onehot"},
        {"encoding": "label"},
        {"dynamics": "deterministic"},
        {"consistency": "mse"},
        {"reward_input": "next_code"},
    ],
)
def test_dynamics_cross_entropy_falls_on_a_fixed_small_dataset(overrides):
    cfg = agent_config({**TINY, **overrides, "lr_wm": 1e-3})
    buf = toy_buffer(cfg)
    agent = DCWMAgent(6, 2, cfg, seed=0)
    rng = np.random.default_rng(0)
    batch = buf.sample(64, rng)
    key = "consistency_loss"
    first = agent.update(batch)[key]
    for _ in range(150):
        last = agent.update(batch)[key]
    assert last < 0.6 * first, (first, last)
    assert np.isfinite(agent.update(batch)["critic_loss"])


def test_next_code_reward_values_actions_only_through_their_predicted_consequence():
    """reward_input=next_code: R reads ĉ' alone, and still learns a reward that is a function of s'."""
    cfg = agent_config({**TINY, "reward_input": "next_code", "lr_wm": 1e-3})
    buf = toy_buffer(cfg)
    agent = DCWMAgent(6, 2, cfg, seed=0)
    m = agent.model
    feat = torch.zeros(4, m.feature_dim)
    nxt = torch.randn(4, m.feature_dim)
    r1 = m.predict_reward(feat, torch.ones(4, 2), nxt)
    r2 = m.predict_reward(feat + 1, -torch.ones(4, 2), nxt)
    torch.testing.assert_close(r1, r2)
    rng = np.random.default_rng(0)
    batch = buf.sample(64, rng)
    first = agent.update(batch)["reward_loss"]
    for _ in range(150):
        last = agent.update(batch)["reward_loss"]
    assert last < 0.5 * first, (first, last)
    with pytest.raises(DcwmError, match="reward_input"):
        AgentConfig(reward_input="action")


def test_agent_is_reproducible_for_a_seed():
    cfg = agent_config(TINY)
    buf = toy_buffer(cfg)
    runs = []
    for _ in range(2):
        agent = DCWMAgent(6, 2, cfg, seed=3)
        rng = np.random.default_rng(3)
        metrics = [agent.update(buf.sample(32, rng))["wm_loss"] for _ in range(3)]
        agent.generator.manual_seed(9)
        runs.append((metrics, agent.act(np.zeros(6, np.float32))))
    assert runs[0][0] == runs[1][0]
    np.testing.assert_array_equal(runs[0][1], runs[1][1])


def test_encoder_bc_term_trains_the_encoder_towards_the_data_actions_and_leaves_the_actor_alone():
    """bc_encoder_coef > 0: the world-model loss gains a BC term whose gradient reaches the encoder, not the actor."""
    buf = toy_buffer(agent_config(TINY))
    batch = buf.sample(64, np.random.default_rng(0))
    plain = DCWMAgent(6, 2, agent_config(TINY), seed=0)
    _, metrics = plain.world_model_loss(plain._tensors(batch))
    assert "encoder_bc_loss" not in metrics
    agent = DCWMAgent(6, 2, agent_config({**TINY, "bc_encoder_coef": 1.0, "lr_wm": 1e-3}), seed=0)
    loss, metrics = agent.world_model_loss(agent._tensors(batch))
    loss.backward()
    assert all(p.grad is None for p in agent.model.actor.parameters())
    assert any(p.grad is not None and p.grad.abs().sum() > 0 for p in agent.model.encoder.parameters())
    first = metrics["encoder_bc_loss"]
    actor_before = [p.detach().clone() for p in agent.model.actor.parameters()]
    for _ in range(100):
        agent.wm_optim.zero_grad(set_to_none=True)
        loss, metrics = agent.world_model_loss(agent._tensors(batch))
        loss.backward()
        agent.wm_optim.step()
    assert metrics["encoder_bc_loss"] < 0.8 * first, (first, metrics["encoder_bc_loss"])
    assert all(torch.equal(a, b) for a, b in zip(actor_before, agent.model.actor.parameters()))
    with pytest.raises(DcwmError):
        AgentConfig(bc_encoder_coef=-1.0)


def test_obs_prior_policy_acts_from_the_observation_learns_by_td3_bc_and_proposes_the_first_plan_action():
    """prior_input=obs: a second actor head reads the observation; `act(mode=policy)` and the planner's first
    prior action use it, the TD3+BC loss trains it, and a checkpoint-shaped state round-trips."""
    cfg = agent_config({**TINY, "prior_input": "obs", "bc_alpha": 2.5, "lr_ac": 1e-3, "actor_update_freq": 1})
    buf = toy_buffer(cfg)
    agent = DCWMAgent(6, 2, cfg, seed=0)
    m = agent.model
    obs = torch.randn(3, 6)
    feat = m.features(m.encode(obs))
    torch.testing.assert_close(m.prior_action(obs, feat), torch.tanh(m.obs_actor(obs)))
    assert not torch.allclose(m.prior_action(obs, feat), m.pi(feat))
    np.testing.assert_allclose(
        agent.act(obs.numpy(), mode="policy"), torch.tanh(m.obs_actor(obs)).detach().numpy(), atol=1e-6
    )
    batch = buf.sample(64, np.random.default_rng(0))
    first = agent.update(batch)["obs_bc_loss"]
    for _ in range(150):
        last = agent.update(batch)["obs_bc_loss"]
    assert last < 0.8 * first, (first, last)  # one fixed batch of random actions: it can only memorise them
    other = DCWMAgent(6, 2, cfg, seed=1)
    other.model.load_state_dict(agent.model.state_dict())
    other.actor_optim.load_state_dict(agent.actor_optim.state_dict())
    np.testing.assert_allclose(other.act(obs.numpy(), mode="policy"), agent.act(obs.numpy(), mode="policy"))
    with pytest.raises(DcwmError, match="prior_input"):
        AgentConfig(prior_input="pixels")
