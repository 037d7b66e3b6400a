"""The agent owns its save format: a checkpoint written before the planner's settings were nested (format 1, a
committed fixture) loads and acts exactly as it did; a saved agent carries its format version; a newer format is
refused in one line; an agent refuses an environment of other sizes."""

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest
import yaml

from dcwm_pipeline.agent import DCWMAgent, agent_config
from dcwm_pipeline.agent.checkpoint import FORMAT_VERSION, SINGLE_TASK_FORMAT, read_checkpoint_info
from dcwm_pipeline.envs import make_env
from dcwm_pipeline.errors import DcwmError

# `dcwm pretrain --preset tiny --steps 20` at 0bffc87
FORMAT1 = Path(__file__).parent / "fixtures" / "checkpoint_format1"
OBS = np.random.default_rng(0).normal(size=(3, 39)).astype(np.float32)
# What the code that wrote FORMAT1 answered (load_agent(FORMAT1, "cpu"), then the calls of the test below).
POLICY_THEN = [
    [0.2669183313846588, -0.5343961119651794, 0.20792992413043976, 0.20248335599899292],
    [-0.26415690779685974, 0.805432140827179, 0.2931988537311554, 0.3196757733821869],
    [0.3106066584587097, -0.7425090074539185, 0.33008915185928345, -0.06130377948284149],
]
PLAN_THEN = [0.24605557322502136, -0.5644740462303162, 0.21571192145347595, 0.23315516114234924]


def test_a_format1_checkpoint_loads_with_its_flat_planner_keys_and_acts_as_it_did():
    assert "format_version" not in json.loads((FORMAT1 / "state.json").read_text())
    assert "mppi_trust_radius" in yaml.safe_load((FORMAT1 / "config.yaml").read_text())["agent"]  # flat, as then
    info = read_checkpoint_info(FORMAT1)
    assert info.config.planner.name == "mppi" and info.config.planner.mppi_trust_radius == 0.05
    assert info.config.planner.num_samples == 32 and info.config.recipe == "offline-to-online"
    agent = DCWMAgent.load(FORMAT1, "cpu")
    np.testing.assert_allclose(agent.act(OBS, mode="policy"), POLICY_THEN, atol=1e-5, rtol=0)
    agent.reset()
    agent.generator.manual_seed(7)
    np.testing.assert_allclose(agent.act(OBS[0]), PLAN_THEN, atol=1e-4, rtol=0)


def test_save_writes_the_format_version_and_nested_planner_and_a_newer_format_is_refused(tmp_path):
    agent = DCWMAgent.load(FORMAT1, "cpu")
    agent.set_planner(mppi_trust_radius=0.2)  # planning otherwise than trained: the checkpoint says so
    ckpt = agent.save(tmp_path / "run", 7, "mw/reach-v3")
    state = json.loads((ckpt / "state.json").read_text())
    assert state["format_version"] == SINGLE_TASK_FORMAT == 2 and state["step"] == 7  # single-task: written as before
    assert "tasks" not in state and FORMAT_VERSION == 3
    planner = yaml.safe_load((ckpt / "config.yaml").read_text())["agent"]["planner"]
    assert planner["name"] == "mppi" and planner["mppi_trust_radius"] == 0.2
    assert agent.cfg.planner.mppi_trust_radius == 0.05  # the agent's own config was never rewritten
    again = DCWMAgent.load(tmp_path / "run", "cpu")
    assert again.cfg == agent.effective_config()
    np.testing.assert_array_equal(again.act(OBS, mode="policy"), agent.act(OBS, mode="policy"))
    state["format_version"] = FORMAT_VERSION + 1
    (ckpt / "state.json").write_text(json.dumps(state))
    with pytest.raises(
        DcwmError, match=r"written by a newer dcwm \(checkpoint format 4; this one reads formats up to 3\)"
    ):
        read_checkpoint_info(tmp_path / "run")
    state["format_version"] = "2"
    (ckpt / "state.json").write_text(json.dumps(state))
    with pytest.raises(DcwmError, match="format_version must be a positive integer"):
        read_checkpoint_info(tmp_path / "run")


def test_an_agent_refuses_an_environment_of_other_sizes():
    agent = DCWMAgent(39, 4, agent_config({"latent_dim": 8, "mlp_dim": 32, "enc_dim": 32}), "cpu")
    env = make_env("dmc/cartpole-swingup")
    try:
        with pytest.raises(
            DcwmError, match=r"sizes \(obs 39, action 4\) that do not fit dmc/cartpole-swingup \(obs 5, action 1\)"
        ):
            agent.check_fits(env.spec)
    finally:
        env.close()


@pytest.mark.parametrize("prior_input", ["obs", "latent"])
def test_acting_reads_the_averaged_prior_and_learning_trains_the_live_one(prior_input, tmp_path):
    import torch
    from conftest import TINY, toy_buffer

    from dcwm_pipeline.agent import load_checkpoint

    cfg = agent_config(
        {**TINY, "prior_input": prior_input, "prior_average": 0.9, "bc_alpha": 0.1, "actor_update_freq": 1}
    )
    agent = DCWMAgent(6, 2, cfg, seed=0)
    m, buf, rng = agent.model, toy_buffer(cfg), np.random.default_rng(0)
    live, avg = m.live_prior, m.prior_avg
    assert live is (m.obs_actor if prior_input == "obs" else m.actor)
    expected = [p.detach().clone() for p in avg.parameters()]
    for _ in range(3):
        agent.update(buf.sample(16, rng))
        # a' = a + (1 − decay)(live − a)
        expected = [e + 0.1 * (p.detach() - e) for e, p in zip(expected, live.parameters())]
    for e, a in zip(expected, avg.parameters()):
        torch.testing.assert_close(a, e)
    assert not any(p.requires_grad for p in avg.parameters())
    obs = np.random.default_rng(1).normal(size=(4, 6)).astype(np.float32)
    o = torch.as_tensor(obs)
    feat = m.features(m.encode(o))
    with torch.no_grad():
        acted = torch.as_tensor(agent.act(obs, mode="policy"))
        torch.testing.assert_close(acted, m.prior_action(o, feat))
        assert not torch.allclose(m.prior_action(o, feat), m.prior_action(o, feat, live=True), atol=1e-4)

    # A checkpoint keeps the average; one saved without it, loaded with an average, starts it at the live weights.
    agent.save(tmp_path / "with", 3, "toy")
    again = DCWMAgent.load(tmp_path / "with", "cpu")
    for a, b in zip(again.model.prior_avg.parameters(), avg.parameters()):
        torch.testing.assert_close(a, b)
    plain = DCWMAgent(6, 2, dataclasses.replace(cfg, prior_average=0.0), seed=0)
    plain.update(buf.sample(16, rng))
    assert plain.model.prior_avg is None
    plain.save(tmp_path / "plain", 1, "toy")
    grown, _ = load_checkpoint(tmp_path / "plain", agent=DCWMAgent(6, 2, cfg, seed=0), with_training_state=False)
    for a, b in zip(grown.model.prior_avg.parameters(), plain.model.live_prior.parameters()):
        torch.testing.assert_close(a, b)
    dropped, _ = load_checkpoint(
        tmp_path / "with",
        agent=DCWMAgent(6, 2, dataclasses.replace(cfg, prior_average=0.0), seed=0),
        with_training_state=False,
    )
    with torch.no_grad():  # the average it was saved with is not what it acts with now
        torch.testing.assert_close(dropped.model.prior_action(o, feat), dropped.model.prior_action(o, feat, live=True))
