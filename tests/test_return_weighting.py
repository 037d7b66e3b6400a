"""Return-weighted actor loss (`bc_return_temperature`): the prior policy copies a dataset's best episodes."""

import numpy as np
import torch
from conftest import TINY

from dcwm_pipeline.agent import DCWMAgent, agent_config
from dcwm_pipeline.agent.agent import return_weights
from dcwm_pipeline.data.episode import Episode
from dcwm_pipeline.data.replay import ReplayBuffer
from dcwm_pipeline.training.online import mixed_batch


def _episode(rng: np.random.Generator, action: float, reward: float, T: int = 20) -> Episode:
    """Observations from one distribution whatever the action; the action is constant, the reward per step fixed."""
    obs = rng.normal(size=(T + 1, 4)).astype(np.float32)
    trunc = np.zeros(T, bool)
    trunc[-1] = True
    return Episode(
        obs,
        np.full((T, 2), action, np.float32),
        np.full(T, reward, np.float32),
        np.zeros(T, bool),
        trunc,
        np.zeros(T, bool),
    )


def test_weights_follow_the_return_ratio_and_are_off_without_a_positive_best():
    w = return_weights(np.array([100.0, 50.0, 10.0]), np.full(3, 100.0), 0.2)
    assert np.isclose(w.mean(), 1.0)
    assert np.isclose(w[0] / w[1], np.exp(0.5 / 0.2)) and np.isclose(w[0] / w[2], np.exp(0.9 / 0.2))
    assert return_weights(np.array([1.0, 2.0]), np.full(2, 2.0), 0.0) is None  # off
    assert return_weights(np.array([-5.0, -1.0]), np.full(2, -1.0), 0.2) is None  # no positive best: no ratio to take
    equal = return_weights(np.array([7.0, 7.0]), np.full(2, 7.0), 0.2)
    assert np.allclose(equal, 1.0)


def test_batches_carry_each_slice_episode_return_and_the_best_of_every_buffer_sampled():
    rng = np.random.default_rng(0)
    offline, online = ReplayBuffer(4, 2, 3, 1, 0.9), ReplayBuffer(4, 2, 3, 1, 0.9)
    offline.add(_episode(rng, 0.5, 2.0))  # return 40
    offline.add(_episode(rng, -0.5, 1.0))  # return 20
    online.add(_episode(rng, 0.0, 3.0))  # return 60: better than anything logged
    b = offline.sample(256, rng)
    assert (b.best_return == 40.0).all()
    assert set(np.unique(b.episode_return)) == {20.0, 40.0}
    assert (b.episode_return[b.actions[:, 0, 0] > 0] == 40.0).all()  # each slice with its own episode's return
    mixed = mixed_batch(offline, online, 64, 0.5, rng)
    assert (mixed.best_return == 60.0).all() and len(mixed.episode_return) == 64 == len(mixed.obs)


def test_the_prior_policy_copies_the_best_episodes_only_when_weighted():
    """Nine poor episodes for each good one, from the same states: behaviour cloning on all of them averages the
    actions (≈ −0.4); weighted by return it takes the good episodes' +0.5."""
    rng = np.random.default_rng(1)
    episodes = [_episode(rng, 0.5, 10.0) for _ in range(4)] + [_episode(rng, -0.5, 1.0) for _ in range(36)]
    means = {}
    for temperature in (0.0, 0.2):
        cfg = agent_config({**TINY, "prior_input": "obs", "bc_alpha": 0.1, "bc_return_temperature": temperature})
        buf = ReplayBuffer(4, 2, cfg.horizon, cfg.n_step, cfg.gamma)
        for ep in episodes:
            buf.add(ep)
        torch.manual_seed(0)
        agent = DCWMAgent(4, 2, cfg, seed=0)
        sample_rng = np.random.default_rng(0)
        for _ in range(300):
            agent.update_prior(buf.sample(cfg.batch_size, sample_rng))
        probe = rng.normal(size=(64, 4)).astype(np.float32)
        means[temperature] = float(agent.act(probe, mode="policy").mean())
    assert means[0.0] < -0.2, means
    assert means[0.2] > 0.3, means
