"""Recipes: every file loads and validates, `paper` is the published agent key by key, precedence is documented,
and the reference details (planner discount, target-update rates) are what the config says."""

import numpy as np
import pytest
import torch
from test_model import TINY, _toy_buffer

from dcwm_pipeline.agent import DCWMAgent
from dcwm_pipeline.config import CONFIGS_DIR, load_recipe
from dcwm_pipeline.errors import DcwmError
from dcwm_pipeline.model import AgentConfig, load_agent_config
from dcwm_pipeline.training.offline import PretrainConfig, auto_steps, pretrain_config

# The published DC-MPC settings (paper + aidanscannell/dcmpc), written out here independently of the code.
PUBLISHED = {
    "latent_dim": 512, "fsq_levels": (5, 3), "enc_dim": 256, "mlp_dim": 512, "num_q": 5, "horizon": 5, "rho": 0.9,
    "consistency_coef": 1.0, "reward_coef": 1.0, "reward_input": "code_action", "obs_norm": False, "encoding": "codebook",
    "dynamics": "stochastic", "consistency": "ce", "gamma": 0.99, "n_step": 3, "tau": 0.005, "policy_noise": 0.2,
    "noise_clip": 0.3, "actor_update_freq": 2, "bc_alpha": 0.0, "bc_encoder_coef": 0.0, "prior_input": "latent", "lr_wm": 1e-4, "lr_ac": 3e-4, "grad_clip": 20.0,
    "batch_size": 512, "mppi_horizon": 3, "iterations": 6, "num_samples": 512, "num_pi_trajs": 24, "num_elites": 64,
    "min_std": 0.05, "max_std": 2.0, "temperature": 0.5, "plan_discount": 0.9, "mppi_action": "sample",
    "mppi_mean_init": "shift", "mppi_trust_radius": None, "explore_start": 1.0, "explore_end": 0.05, "explore_episodes": 250,
}


def test_paper_recipe_at_the_paper_preset_is_the_published_agent_key_by_key():
    cfg = load_agent_config("paper", recipe="paper")
    assert cfg.recipe == "paper" and cfg.preset == "paper"
    for key, value in PUBLISHED.items():
        assert getattr(cfg, key) == value, key
    assert load_recipe("paper").finetune["seed_episodes"] == 10


@pytest.mark.parametrize("recipe", sorted(p.stem for p in (CONFIGS_DIR / "recipe").glob("*.yaml")))
@pytest.mark.parametrize("preset", sorted(p.stem for p in (CONFIGS_DIR / "agent").glob("*.yaml")))
def test_every_recipe_loads_and_validates_with_every_preset(recipe, preset):
    cfg = load_agent_config(preset, recipe=recipe)
    assert cfg.recipe == recipe and cfg.preset == preset
    r = load_recipe(recipe)
    PretrainConfig(datasets=("x.hdf5",), **r.pretrain)  # the schedule keys are real fields
    from dcwm_pipeline.training.online import FinetuneConfig

    FinetuneConfig(task="mw/reach-v3", **r.finetune)


def test_precedence_preset_then_recipe_then_overrides():
    small = load_agent_config("small")
    o2o = load_agent_config("small", recipe="offline-to-online")
    assert small.gamma == 0.99 and o2o.gamma == 0.95  # the recipe wins over the preset
    assert o2o.latent_dim == small.latent_dim  # sizes stay the preset's
    assert load_agent_config("small", {"gamma": 0.9}, recipe="offline-to-online").gamma == 0.9  # --set wins over both
    assert o2o.mppi_trust_radius == 0.05 and o2o.trust_radius_end is None and o2o.bc_alpha == 0.1 and o2o.prior_input == "obs"
    cfg = pretrain_config(datasets=("x.hdf5",))
    assert cfg.recipe == "offline-to-online" and cfg.steps is None
    assert pretrain_config(datasets=("x.hdf5",), steps=7).steps == 7


def test_unknown_recipe_or_a_path_is_one_clear_error():
    with pytest.raises(DcwmError, match="unknown recipe 'fast'; choose from offline-to-online, paper"):
        load_agent_config("small", recipe="fast")
    with pytest.raises(DcwmError, match="unknown recipe"):
        load_recipe("../agent/small")
    with pytest.raises(DcwmError, match="unknown preset"):
        load_agent_config("../recipe/paper")


def test_pretraining_updates_follow_the_data_size():
    cfg = PretrainConfig(datasets=("x",))
    assert auto_steps(cfg, 100, 256) == cfg.min_steps  # a tiny dataset still gets the minimum
    assert auto_steps(cfg, 9_000, 256) == round(cfg.epochs * 9_000 / 256)
    assert auto_steps(cfg, 10**7, 256) == cfg.max_steps


def _moved(net, target, before):
    return any(not torch.equal(p, b) for p, b in zip(target.parameters(), before)) if before else False


def test_q_target_follows_every_update_and_the_policy_target_only_actor_steps():
    cfg = AgentConfig(**TINY)
    agent = DCWMAgent(6, 2, cfg, seed=0)
    buf = _toy_buffer(cfg)
    rng = np.random.default_rng(0)
    m = agent.model
    for update in range(4):
        q_before = [p.clone() for p in m.critic_target.parameters()]
        pi_before = [p.clone() for p in m.actor_target.parameters()]
        agent.update(buf.sample(16, rng))
        assert _moved(m.critic, m.critic_target, q_before), update
        assert _moved(m.actor, m.actor_target, pi_before) == (update % cfg.actor_update_freq == 0), update
    # and by exactly τ of the way: target' = target + τ (online − target)
    q_before = [p.clone() for p in m.critic_target.parameters()]
    agent.update(buf.sample(16, rng))
    expected = q_before[0] + cfg.tau * (next(m.critic.parameters()) - q_before[0])
    torch.testing.assert_close(next(m.critic_target.parameters()), expected)


@pytest.mark.parametrize("command, config", [("pretrain", PretrainConfig), ("finetune", "FinetuneConfig"), ("evaluate", "EvaluateConfig")])
def test_help_states_the_dataclass_defaults(command, config):
    """Flags default to "not given" so the dataclass holds each default once; `--help` names them: keep both in step."""
    import re

    import typer
    from dcwm_pipeline.cli.app import app

    from dcwm_pipeline.evaluation.evaluate import EvaluateConfig
    from dcwm_pipeline.training.online import FinetuneConfig

    cls = {"FinetuneConfig": FinetuneConfig, "EvaluateConfig": EvaluateConfig}.get(config, config)
    fields = {f.name: f.default for f in __import__("dataclasses").fields(cls)}
    checked = 0
    for param in typer.main.get_command(app).commands[command].params:
        m = re.search(r"\(default: ([-\w.]+)[,;).]", param.help or "")
        if m and fields.get(param.name) is not None:  # None: a default that depends (on the checkpoint, the data)
            assert str(fields[param.name]) == m.group(1), (command, param.name)
            checked += 1
    assert checked >= 1
