"""The one episode loop: `rollout`'s per-step hook, and the online loop's episodes through it equal the hand-written
loop it replaced (same actions, observations, updates, metrics and random streams, bit for bit)."""

import numpy as np
import pytest
import torch

from dcwm_pipeline.agent import DCWMAgent
from dcwm_pipeline.agent.config import load_agent_config
from dcwm_pipeline.agent.policy import AgentPolicy
from dcwm_pipeline.data.episode import Episode
from dcwm_pipeline.data.replay import ReplayBuffer
from dcwm_pipeline.envs import load_env_config, make_env
from dcwm_pipeline.policies import RandomPolicy, make_policy
from dcwm_pipeline.rollout import rollout, rollout_batch
from dcwm_pipeline.settings import FinetuneConfig
from dcwm_pipeline.training.online import _learning_episode, mixed_batch


def test_the_step_hook_sees_every_step_after_it_is_taken_and_before_the_next_act():
    env = make_env("mw/reach-v3", load_env_config("mw", {"max_env_steps": 20}))
    seen = []
    try:
        ep = rollout(
            env,
            make_policy("scripted", env.spec, noise=0.1, seed=3),
            3,
            on_step=lambda t, obs, act, step: seen.append((t, obs.copy(), act.copy(), step.observation, step.reward)),
        )
        plain = rollout(env, make_policy("scripted", env.spec, noise=0.1, seed=3), 3)
        with pytest.raises(ValueError, match="one environment"):
            rollout_batch([env, env], AgentPolicy(None, "mppi"), [0, 1], on_step=lambda *a: None)
    finally:
        env.close()
    assert [s[0] for s in seen] == list(range(ep.length)) == list(range(10))
    for t, obs, act, next_obs, reward in seen:
        assert np.array_equal(obs, ep.observations[t]) and np.array_equal(act, ep.actions[t])
        assert np.array_equal(next_obs, ep.observations[t + 1]) and reward == ep.rewards[t]
    # it only watches
    assert np.array_equal(ep.observations, plain.observations) and np.array_equal(ep.actions, plain.actions)


def test_the_step_hook_stops_where_the_episode_ends():
    env = make_env("mw/reach-v3", load_env_config("mw", {"terminate_on_success": True}))
    steps = []
    try:
        ep = rollout(env, make_policy("scripted", env.spec), 0, on_step=lambda t, obs, act, step: steps.append(step))
    finally:
        env.close()
    assert ep.length < env.spec.episode_length and len(steps) == ep.length
    assert steps[-1].terminated and not any(s.terminated for s in steps[:-1])


def _hand_written_episode(env, agent, offline, online, cfg, seed, std, rng, learning):
    """The online loop's own episode loop before it used `rollout` (kept here as the reference)."""
    policy = AgentPolicy(agent, cfg.act, explore_std=std)
    spec = env.spec
    T = spec.episode_length
    obs = np.empty((T + 1, spec.obs_dim), np.float32)
    act = np.empty((T, spec.act_dim), np.float32)
    rew = np.empty(T, np.float32)
    term, trunc, succ = np.zeros(T, bool), np.zeros(T, bool), np.zeros(T, bool)
    policy.reset(seed)
    obs[0] = env.reset(seed)
    metrics = {}
    for t in range(T):
        act[t] = policy.act(obs[t])
        step = env.step(act[t])
        obs[t + 1], rew[t], term[t], trunc[t], succ[t] = (
            step.observation,
            step.reward,
            step.terminated,
            step.truncated,
            step.success,
        )
        ends = step.terminated or step.truncated or t == T - 1
        if learning:
            for i in range(cfg.updates_per_step):
                logs = ends and i == cfg.updates_per_step - 1
                metrics = (
                    agent.update(mixed_batch(offline, online, agent.cfg.batch_size, cfg.offline_ratio, rng), log=logs)
                    or metrics
                )
        if ends:
            break
    n = t + 1
    trunc[t] = trunc[t] or not term[t]
    ep = Episode(
        obs[: n + 1], act[:n], rew[:n], term[:n], trunc[:n], succ[:n], info={"seed": int(seed), "explore_std": std}
    )
    return ep, metrics


@pytest.mark.parametrize("act", ["mppi", "policy"])
def test_online_episodes_through_rollout_are_the_hand_written_loops(act):
    env = make_env("mw/reach-v3", load_env_config("mw", {"max_env_steps": 24}))
    spec = env.spec
    agent_cfg = load_agent_config("tiny", {"plan": act != "policy"}, recipe="paper")  # the loop acts the agent's way
    cfg = FinetuneConfig(task="mw/reach-v3", from_scratch=True, preset="tiny", updates_per_step=2, act=act)
    runs = []
    try:
        for loop in (_hand_written_episode, _learning_episode):
            torch.manual_seed(0)
            agent = DCWMAgent(spec.obs_dim, spec.act_dim, agent_cfg, torch.device("cpu"), seed=0)
            online = ReplayBuffer(spec.obs_dim, spec.act_dim, agent_cfg.horizon, agent_cfg.n_step, agent_cfg.gamma)
            online.add(rollout(env, RandomPolicy(spec.act_dim), 5))
            rng = np.random.default_rng(0)
            ep, metrics = loop(env, agent, None, online, cfg, 11, 0.3, rng, True)
            runs.append((ep, metrics, agent, rng))
    finally:
        env.close()
    (ref, ref_metrics, ref_agent, ref_rng), (got, got_metrics, got_agent, got_rng) = runs
    for name in ("observations", "actions", "rewards", "terminations", "truncations", "success"):
        assert np.array_equal(getattr(ref, name), getattr(got, name)), name
    assert got.info == ref.info and got.images == ref.images == {} and got.length == ref.length == 12
    assert got_metrics == ref_metrics and "wm_loss" in got_metrics  # the last update's metrics, logged once
    assert got_agent.updates == ref_agent.updates == 2 * 12
    assert got_rng.bit_generator.state == ref_rng.bit_generator.state
    ref_w, got_w = ref_agent.model.state_dict(), got_agent.model.state_dict()
    assert all(torch.equal(ref_w[k], got_w[k]) for k in ref_w)
    assert torch.equal(ref_agent.generator.get_state(), got_agent.generator.get_state())
