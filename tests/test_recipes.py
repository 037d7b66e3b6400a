"""Recipes: every file loads and validates, `paper` is the published agent key by key, precedence is documented,
and the reference details (planner discount, target-update rates) are what the config says."""

import numpy as np
import pytest
import torch
from conftest import TINY, toy_buffer

from dcwm_pipeline.agent import DCWMAgent, agent_config, load_agent_config
from dcwm_pipeline.agent.planners import MPPIConfig
from dcwm_pipeline.config import CONFIGS_DIR, load_recipe, read_yaml
from dcwm_pipeline.errors import DcwmError
from dcwm_pipeline.training.offline import PretrainConfig, auto_steps, pretrain_config

# The published DC-MPC settings (paper + aidanscannell/dcmpc), written out here independently of the code.
PUBLISHED = {
    "latent_dim": 512,
    "fsq_levels": (5, 3),
    "enc_dim": 256,
    "mlp_dim": 512,
    "num_q": 5,
    "horizon": 5,
    "rho": 0.9,
    "consistency_coef": 1.0,
    "reward_coef": 1.0,
    "reward_input": "code_action",
    "obs_norm": False,
    "encoding": "codebook",
    "dynamics": "stochastic",
    "consistency": "ce",
    "gamma": 0.99,
    "n_step": 3,
    "tau": 0.005,
    "policy_noise": 0.2,
    "noise_clip": 0.3,
    "actor_update_freq": 2,
    "bc_alpha": 0.0,
    "bc_encoder_coef": 0.0,
    "prior_input": "latent",
    "lr_wm": 1e-4,
    "lr_ac": 3e-4,
    "grad_clip": 20.0,
    "batch_size": 512,
    "mppi_horizon": 3,
    "iterations": 6,
    "num_samples": 512,
    "num_pi_trajs": 24,
    "num_elites": 64,
    "min_std": 0.05,
    "max_std": 2.0,
    "temperature": 0.5,
    "plan_discount": 0.9,
    "mppi_action": "sample",
    "mppi_mean_init": "shift",
    "mppi_trust_radius": None,
    "explore_start": 1.0,
    "explore_end": 0.05,
    "explore_episodes": 250,
}


def test_paper_recipe_at_the_paper_preset_is_the_published_agent_key_by_key():
    cfg = load_agent_config("paper", recipe="paper")
    assert cfg.recipe == "paper" and cfg.preset == "paper"
    for key, value in PUBLISHED.items():
        assert getattr(cfg.planner if hasattr(cfg.planner, key) else cfg, key) == value, key
    assert load_recipe("paper").finetune["seed_episodes"] == 10


@pytest.mark.parametrize("recipe", sorted(p.stem for p in (CONFIGS_DIR / "recipe").glob("*.yaml")))
@pytest.mark.parametrize("preset", sorted(p.stem for p in (CONFIGS_DIR / "agent").glob("*.yaml")))
def test_every_recipe_loads_and_validates_with_every_preset(recipe, preset):
    """Each key the preset file or the recipe's agent section sets is the agent's value (the recipe's where both
    set it), read from the files here, not from the loader."""
    cfg = load_agent_config(preset, recipe=recipe)
    r = load_recipe(recipe)
    expected = {**read_yaml(CONFIGS_DIR / "agent" / f"{preset}.yaml"), **r.agent}
    assert expected
    for key, value in expected.items():
        got = getattr(cfg.planner if hasattr(cfg.planner, key) else cfg, key)
        assert (list(got) if isinstance(got, tuple) else got) == value, key
    PretrainConfig(datasets=("x.hdf5",), **r.pretrain)  # the schedule keys are real fields
    from dcwm_pipeline.training.online import FinetuneConfig

    FinetuneConfig(task="mw/reach-v3", **r.finetune)


def test_precedence_preset_then_recipe_then_overrides():
    small = load_agent_config("small")
    o2o = load_agent_config("small", recipe="offline-to-online")
    assert small.gamma == 0.99 and o2o.gamma == 0.95  # the recipe wins over the preset
    assert o2o.latent_dim == small.latent_dim  # sizes stay the preset's
    assert load_agent_config("small", {"gamma": 0.9}, recipe="offline-to-online").gamma == 0.9  # --set wins over both
    assert (
        o2o.planner.mppi_trust_radius == 0.05
        and o2o.trust_radius_end is None
        and o2o.bc_alpha == 0.1
        and o2o.prior_input == "obs"
    )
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
    cfg = agent_config(TINY)
    agent = DCWMAgent(6, 2, cfg, seed=0)
    buf = toy_buffer(cfg)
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


@pytest.mark.parametrize("command", ["collect", "pretrain", "finetune", "evaluate", "sweep"])
def test_help_states_the_dataclass_defaults(command):
    """Flags default to "not given" so the dataclass holds each default once; `--help` reads it from there
    (cli.common.default_of): every "(default: X)" of a flag named like a field is that field's default."""
    import dataclasses
    import re

    import typer
    from dcwm_pipeline.cli.app import app

    from dcwm_pipeline import settings
    from dcwm_pipeline.sweep.spec import SweepSpec

    cls = {
        "collect": settings.CollectConfig,
        "pretrain": settings.PretrainConfig,
        "finetune": settings.FinetuneConfig,
        "evaluate": settings.EvaluateConfig,
        "sweep": SweepSpec,
    }[command]

    def shown(value) -> str:  # how a default reads in --help: a tuple comma-joined ("none" if empty), None "none"
        if isinstance(value, tuple):
            return ",".join(map(str, value)) or "none"
        return "none" if value is None else str(value)

    # the field's own default, read here from the dataclass, not through default_of (which wrote the help text)
    # None: it depends (on the checkpoint, the data)
    fields = {
        f.name: f.default_factory() if f.default_factory is not dataclasses.MISSING else f.default
        for f in dataclasses.fields(cls)
        if f.default is not None
    }
    checked = 0
    for param in typer.main.get_command(app).commands[command].params:
        name = {"fmt": "formats"}.get(param.name, param.name)
        m = re.search(r"\(default: ([-\w./,]+)[,;)]", param.help or "")
        if m and name in fields:
            assert shown(fields[name]) == m.group(1), (command, param.name)
            checked += 1
    assert checked >= 3
    if command == "collect":  # two known values, written here by hand
        assert fields["task"] == "mw/reach-v3" and fields["policy"] == "scripted"


# ---- where each setting comes from, read back from what the commands write: one order on every command,
# dataclass default < preset < recipe < checkpoint < flags (--set agent, --env protocol, --plan planner).


def _dcwm(*args):
    """`dcwm ARGS` in this process (typer's CliRunner), so the configs/ a test patches in is the one read."""
    from dcwm_pipeline.cli.app import app
    from typer.testing import CliRunner

    result = CliRunner().invoke(app, [str(a) for a in args])
    assert result.exit_code == 0, result.output + str(result.exception)
    return result


def _evaluate_one(checkpoint, out, *extra):
    """`dcwm evaluate` of one episode on the CPU without baselines: what a test reads back is its eval_info.json."""
    return _dcwm(
        "evaluate",
        "--checkpoint",
        checkpoint,
        "--episodes",
        1,
        "--no-baselines",
        "--device",
        "cpu",
        *extra,
        "--out",
        out,
    )


@pytest.fixture(scope="module")
def layers(tmp_path_factory):
    """configs/ plus a preset and a recipe that set the same keys, so each layer's win shows; then a dataset of
    20-env-step episodes, a tiny pretrain on it and a fine-tuning of that, with flags on top."""
    import shutil

    import yaml

    from dcwm_pipeline import config
    from dcwm_pipeline.config import read_yaml

    root = tmp_path_factory.mktemp("layers")
    shutil.copytree(CONFIGS_DIR, root / "configs")
    preset = {**read_yaml(CONFIGS_DIR / "agent" / "tiny.yaml"), "gamma": 0.5, "explore_episodes": 3, "num_samples": 16}
    (root / "configs" / "agent" / "layers.yaml").write_text(yaml.safe_dump(preset))
    recipe = {
        "agent": {"gamma": 0.95, "explore_episodes": 25, "mppi_mean_init": "policy", "mppi_trust_radius": 0.05},
        "pretrain": {"log_every": 1},
        "finetune": {"offline_ratio": 0.25},
    }
    (root / "configs" / "recipe" / "layers.yaml").write_text(yaml.safe_dump(recipe))
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(config, "CONFIGS_DIR", root / "configs")
        _dcwm("collect", "--episodes", 2, "--env", "max_env_steps=20", "--out", root / "data")
        _dcwm(
            "pretrain",
            "--dataset",
            root / "data" / "reach-v3_scripted.hdf5",
            "--preset",
            "layers",
            "--recipe",
            "layers",
            "--steps",
            2,
            "--set",
            "gamma=0.9",
            "--device",
            "cpu",
            "--out",
            root / "pre",
        )
        ft_args = [
            "finetune",
            "--checkpoint",
            root / "pre",
            "--eval-every",
            40,
            "--eval-episodes",
            1,
            "--checkpoint-every",
            20,
            "--set",
            "explore_episodes=9",
            "--set",
            "mppi_trust_radius=0.1",
            "--device",
            "cpu",
            "--out",
            root / "ft",
        ]
        _dcwm(*ft_args, "--steps", 40, "--env", "max_env_steps=20")
        yield root, ft_args


def test_agent_keys_preset_then_recipe_then_checkpoint_then_set(layers):
    import yaml

    from dcwm_pipeline.agent.checkpoint import read_checkpoint_info

    root, _ = layers
    pre, ft = read_checkpoint_info(root / "pre").config, read_checkpoint_info(root / "ft").config
    assert MPPIConfig.num_samples == 512 and pre.planner.num_samples == 16  # the preset over the dataclass
    assert pre.explore_episodes == 25  # the recipe over the preset (3)
    assert pre.gamma == 0.9  # pretrain --set over the recipe (0.95) and the preset (0.5)
    assert ft.gamma == 0.9  # the checkpoint over the recipe and the preset: finetune applies neither again
    assert ft.explore_episodes == 9  # finetune --set over the checkpoint (25)
    assert ft.planner.num_samples == 16 and ft.recipe == "layers" and ft.preset == "layers"
    written = yaml.safe_load((root / "ft" / "config.yaml").read_text())
    assert written["agent"]["explore_episodes"] == 9 and written["finetune"]["offline_ratio"] == 0.25  # recipe over 0.5
    assert yaml.safe_load((root / "pre" / "config.yaml").read_text())["pretrain"]["log_every"] == 1  # recipe over 50


def test_planner_keys_trained_with_set_then_the_checkpoints_then_plan(layers, tmp_path):
    import json

    from dcwm_pipeline.agent.checkpoint import read_checkpoint_info
    from dcwm_pipeline.data import open_dataset

    root, _ = layers
    assert read_checkpoint_info(root / "pre").config.planner.mppi_trust_radius == 0.05  # the recipe's
    # finetune --set: the planner it trained with
    assert read_checkpoint_info(root / "ft").config.planner.mppi_trust_radius == 0.1
    _evaluate_one(root / "ft", tmp_path / "a")
    _evaluate_one(root / "ft", tmp_path / "b", "--plan", "mppi_trust_radius=0.3")
    a, b = (json.loads((tmp_path / k / "eval_info.json").read_text()) for k in "ab")
    assert a["agent"]["planner"]["mppi_trust_radius"] == 0.1 and a["planner"] == {}  # the checkpoint's
    # --plan over it
    assert b["agent"]["planner"]["mppi_trust_radius"] == 0.3 and b["planner"] == {"mppi_trust_radius": 0.3}
    _dcwm(
        "collect",
        "--policy",
        f"agent:{root / 'ft'}",
        "--episodes",
        1,
        "--plan",
        "mppi_trust_radius=0.3",
        "--out",
        tmp_path,
    )
    with open_dataset(tmp_path / "reach-v3_agent.hdf5") as ds:
        assert ds.metadata.env_config["max_env_steps"] == 20  # a fine-tuned agent acts in its protocol
        assert "mppi_trust_radius: 0.3" in ds.config_text


def test_env_keys_configs_env_then_finetune_env_then_evaluate_env(layers, tmp_path, monkeypatch):
    import json

    import yaml
    from dcwm_pipeline.cli.app import app
    from typer.testing import CliRunner

    from dcwm_pipeline import config
    from dcwm_pipeline.agent.checkpoint import read_checkpoint_info
    from dcwm_pipeline.envs import load_env_config

    root, ft_args = layers
    assert load_env_config("mw").max_env_steps == 200 and read_checkpoint_info(root / "pre").env == {}  # configs/env/
    assert read_checkpoint_info(root / "ft").env["max_env_steps"] == 20  # finetune --env, recorded with the checkpoint
    assert yaml.safe_load((root / "ft" / "config.yaml").read_text())["env"]["max_env_steps"] == 20
    _evaluate_one(root / "ft", tmp_path / "a")
    _evaluate_one(root / "ft", tmp_path / "b", "--env", "max_env_steps=10")
    a, b = (json.loads((tmp_path / k / "eval_info.json").read_text()) for k in "ab")
    assert a["protocol"]["max_env_steps"] == 20 and a["episodes"][0]["length"] == 10  # the checkpoint's protocol
    assert b["protocol"]["max_env_steps"] == 10 and b["episodes"][0]["length"] == 5  # evaluate --env over it

    monkeypatch.setattr(config, "CONFIGS_DIR", root / "configs")
    _dcwm(*ft_args, "--steps", 60, "--resume")  # --resume keeps the run's protocol without --env
    info = read_checkpoint_info(root / "ft")
    assert info.extra["env_steps"] == 60 and info.extra["episode"] == 3 and info.env["max_env_steps"] == 20
    other = CliRunner().invoke(
        app, [str(a) for a in (*ft_args, "--steps", 80, "--resume", "--env", "max_env_steps=30")]
    )
    assert other.exit_code == 2 and "ran with max_env_steps=20; resume it with the same --env values" in other.stderr
    assert read_checkpoint_info(root / "ft").extra["env_steps"] == 60


def test_a_checkpoints_protocol_is_checked_when_it_is_read(layers, tmp_path):
    import json
    import re
    import shutil

    from dcwm_pipeline.agent.checkpoint import read_checkpoint_info

    root, _ = layers
    ckpt = tmp_path / "ckpt"
    shutil.copytree(read_checkpoint_info(root / "ft").path, ckpt)
    for env, fragment in (
        ({"frame_skip": 2}, "unknown config key(s) frame_skip for EnvConfig"),
        ({"max_env_steps": 0}, "max_env_steps (--env max_env_steps=…) must be in [1, 1000000]"),
        ({"max_env_steps": [20]}, "env holds a value that is not a plain number"),
    ):
        state = json.loads((ckpt / "state.json").read_text())
        (ckpt / "state.json").write_text(json.dumps({**state, "env": env}))
        with pytest.raises(DcwmError, match=f"^{re.escape(str(ckpt.resolve()))}: state.json env") as err:
            read_checkpoint_info(ckpt)
        assert fragment in str(err.value)
