"""Frozen dataclass configs built from YAML files in `configs/`, with `key=value` overrides."""

from __future__ import annotations

import dataclasses
import types
import typing
from pathlib import Path
from typing import Any, TypeVar

import yaml

from dcwm_pipeline.errors import DcwmError

T = TypeVar("T")

_PACKAGE = Path(__file__).resolve().parent
# An installed package carries configs/ inside it (pyproject maps the top-level folder there); a source tree
# or editable install reads the top-level folder itself, the one source.
CONFIGS_DIR = _PACKAGE / "configs" if (_PACKAGE / "configs").is_dir() else _PACKAGE.parent / "configs"


def yaml_error(exc: yaml.YAMLError) -> str:
    """A YAML error in a few words (PyYAML's message spans several lines and quotes the input)."""
    problem = getattr(exc, "problem", None) or str(exc).splitlines()[0]
    mark = getattr(exc, "problem_mark", None)
    return f"{problem} (line {mark.line + 1}, column {mark.column + 1})" if mark is not None else str(problem)


def read_yaml(path: Path) -> dict[str, Any]:
    """Read a YAML mapping (safe_load: no tag runs code); a missing or malformed file is a user error."""
    try:
        data = yaml.safe_load(Path(path).read_text())
    except FileNotFoundError:
        raise DcwmError(f"config file not found: {path}") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise DcwmError(f"cannot read config file {path}: {getattr(exc, 'strerror', None) or 'not UTF-8 text'}") from None
    except yaml.YAMLError as exc:
        raise DcwmError(f"config file {path} is not valid YAML: {yaml_error(exc)}") from None
    if data is None:
        return {}
    if not isinstance(data, dict):
        raise DcwmError(f"config file {path} must hold a mapping, got {type(data).__name__}")
    return data


def _coerce(value: Any, annotation: Any, key: str) -> Any:
    """Convert a YAML/CLI value to the annotated field type (ints, floats, bools, tuples)."""
    origin = typing.get_origin(annotation)
    if origin in (typing.Union, types.UnionType):
        args = [a for a in typing.get_args(annotation) if a is not type(None)]
        if value is None:
            return None
        return _coerce(value, args[0], key)
    if origin is tuple:
        (inner, *_rest) = typing.get_args(annotation) or (Any,)
        if isinstance(value, str):
            value = [v for v in value.split(",") if v]
        if not isinstance(value, list | tuple):
            raise DcwmError(f"config key {key!r} expects a list, e.g. [5, 3], got {value!r}")
        return tuple(_coerce(v, inner, key) for v in value)
    if annotation is bool:
        if isinstance(value, str):
            if value.lower() in ("1", "true", "yes", "on"):
                return True
            if value.lower() in ("0", "false", "no", "off"):
                return False
            raise DcwmError(f"config key {key!r} expects true/false, got {value!r}")
        return bool(value)
    if annotation in (int, float, str):
        try:
            if annotation is int and isinstance(value, float) and not value.is_integer():
                raise ValueError
            return annotation(value)
        except (TypeError, ValueError):
            raise DcwmError(f"config key {key!r} expects {annotation.__name__}, got {value!r}") from None
    return value


# Every settings dataclass and what its keys are, so an unknown key can be named where it belongs. The classes
# live in modules above this one: they are imported only when an error needs them.
SETTINGS = {
    "AgentConfig": ("dcwm_pipeline.model.config", "an agent setting (--set on pretrain and finetune, a preset or recipe; "
                    "a planner key also --plan on collect and evaluate)"),
    "EnvConfig": ("dcwm_pipeline.envs.base", "an environment protocol setting (--env on collect, finetune and evaluate, "
                  "configs/env/)"),
    "PretrainConfig": ("dcwm_pipeline.settings", "a pretrain option (a `dcwm pretrain` flag, a recipe's pretrain:)"),
    "FinetuneConfig": ("dcwm_pipeline.settings", "a finetune option (a `dcwm finetune` flag, a recipe's finetune:)"),
}


def belongs_elsewhere(cls: type, keys: list[str]) -> str:
    """'; x is an environment protocol setting (…)' for the unknown keys another settings dataclass has."""
    import importlib

    notes = []
    for name, (module, what) in SETTINGS.items():
        if name != cls.__name__:
            other = {f.name for f in dataclasses.fields(getattr(importlib.import_module(module), name))}
            hits = [k for k in keys if k in other]
            if hits:
                notes.append(f"{', '.join(hits)} {'is' if len(hits) == 1 else 'are'} {what}")
    return "".join(f"; {note}" for note in notes)


def build(cls: type[T], values: dict[str, Any]) -> T:
    """Build a dataclass from a mapping, rejecting unknown keys with the list of known ones (and, for a key of
    another settings dataclass, where it belongs)."""
    hints = typing.get_type_hints(cls)
    names = {f.name for f in dataclasses.fields(cls)}  # type: ignore[arg-type]
    unknown = sorted(set(values) - names)
    if unknown:
        raise DcwmError(f"unknown config key(s) {', '.join(unknown)} for {cls.__name__}{belongs_elsewhere(cls, unknown)}; "
                        f"known: {', '.join(sorted(names))}")
    kwargs = {k: _coerce(v, hints[k], k) for k, v in values.items()}
    return check_values(cls(**kwargs))


# Ranges of every numeric setting (a user's flag or --set value, a recipe's, a checkpoint's): (low, high, low
# excluded). Far outside them a value is a typo or hostile: `--seed -1`, a batch of 10¹⁰, a 10¹² latent.
SEED_MAX = 2**32 - 1
BIG = 10**9
RANGES: dict[str, dict[str, tuple[float, float, bool]]] = {
    "PretrainConfig": {"steps": (1, BIG, False), "epochs": (0, 10**6, True), "prior_epochs": (0, 10**6, False), "prior_min_steps": (0, BIG, False), "min_steps": (1, BIG, False),
                       "max_steps": (1, BIG, False), "seed": (0, SEED_MAX, False), "checkpoint_every": (1, BIG, False),
                       "log_every": (1, BIG, False), "eval_every": (1, BIG, False), "heldout_fraction": (0, 0.9, False)},
    "FinetuneConfig": {"steps": (1, BIG, False), "seed": (0, SEED_MAX, False), "offline_ratio": (0, 1, False),
                       "updates_per_step": (1, 1000, False), "seed_episodes": (0, 10**6, False),
                       "eval_every": (1, BIG, False), "eval_episodes": (1, 10**5, False),
                       "checkpoint_every": (1, BIG, False), "log_model_every": (0, BIG, False)},
    "CollectConfig": {"episodes": (1, 10**7, False), "seed": (0, SEED_MAX, False), "noise": (0, 100, False),
                      "epsilon": (0, 1, False), "image_size": (16, 1024, False)},
    "EvaluateConfig": {"episodes": (1, 10**5, False), "seed": (0, SEED_MAX, False), "videos": (0, 10**5, False),
                       "batch_envs": (1, 1000, False),
                       "video_size": (16, 1024, False)},
    "EnvConfig": {"action_repeat": (1, 1000, False), "max_env_steps": (1, 1_000_000, False)},
    "AgentConfig": {
        "latent_dim": (1, 16384, False), "enc_dim": (1, 16384, False), "mlp_dim": (1, 16384, False), "num_q": (2, 64, False),
        "horizon": (1, 1000, False), "rho": (0, 1, True), "consistency_coef": (0, 1e6, False), "reward_coef": (0, 1e6, False),
        "gumbel_tau": (0, 1e3, True), "reward_scale": (0, 1e6, True), "gamma": (0, 1, True), "n_step": (1, 1000, False),
        "tau": (0, 1, True), "policy_noise": (0, 100, False), "noise_clip": (0, 100, False),
        "actor_update_freq": (1, 10**6, False), "bc_alpha": (0, 1e6, False), "lr_wm": (0, 1, True), "lr_ac": (0, 1, True),
        "grad_clip": (0, 1e9, True), "batch_size": (1, 65536, False), "mppi_horizon": (1, 1000, False),
        "iterations": (1, 1000, False), "num_samples": (1, 65536, False), "num_pi_trajs": (0, 65536, False),
        "num_elites": (1, 65536 * 2, False), "min_std": (0, 100, False), "max_std": (0, 100, False),
        "temperature": (0, 1e6, True), "plan_discount": (0, 1, True), "mppi_init_std": (0, 100, True),
        "mppi_trust_radius": (0, 100, True), "trust_radius_end": (0, 100, True), "explore_start": (0, 100, False),
        "explore_end": (0, 100, False), "explore_episodes": (0, BIG, False), "bc_encoder_coef": (0, 1e6, False)},
}
FLAG_CONFIGS = ("PretrainConfig", "FinetuneConfig", "CollectConfig", "EvaluateConfig")  # fields named by --flags


def setting_label(cls_name: str, key: str) -> str:
    if cls_name in FLAG_CONFIGS:
        return f"--{key.replace('_', '-')}"
    return f"{key} ({'--env' if cls_name == 'EnvConfig' else '--set'} {key}=…)"


def check_values(config: T) -> T:
    """Every numeric field of `config` in its range (RANGES), finite, and an int where an int is meant."""
    import math

    name = type(config).__name__
    for key, (lo, hi, lo_open) in RANGES.get(name, {}).items():
        value = getattr(config, key, None)
        if value is None:
            continue
        label = setting_label(name, key)
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise DcwmError(f"{label} must be a number, got {value!r}")
        if not math.isfinite(value):
            raise DcwmError(f"{label} must be a finite number, got {value}")
        if value < lo or value > hi or (lo_open and value == lo):
            high = hi if isinstance(hi, int) else format(hi, "g")
            rule = (f"> {lo:g}" if lo_open else f"≥ {lo:g}") if hi == BIG else f"in {'(' if lo_open else '['}{lo:g}, {high}]"
            raise DcwmError(f"{label} must be {rule}, got {value if isinstance(value, int) else format(value, 'g')}")
    return config


def parse_overrides(pairs: list[str] | None, flag: str = "--set") -> dict[str, Any]:
    """Turn `key=value` strings from `--set`/`--env`/`--plan` into a mapping; values are parsed as YAML scalars."""
    out: dict[str, Any] = {}
    for pair in pairs or []:
        key, sep, raw = pair.partition("=")
        if not sep or not key.strip():
            raise DcwmError(f"{flag} {pair!r} must look like key=value")
        try:
            out[key.strip()] = yaml.safe_load(raw) if raw else ""
        except yaml.YAMLError as exc:  # a syntax error, or a tag such as !!python/… (safe_load runs none)
            raise DcwmError(f"{flag} {pair!r}: the value is not a plain YAML value ({yaml_error(exc)})") from None
    return out


# The one flag of each kind of setting, with the same meaning on every command that takes it (README "Recipes and
# presets"): flag → (what it sets, the commands that take it). While training, planner keys are part of the agent
# (--set): they are what the run acts with; --plan changes how a trained agent plans.
CHANNELS: dict[str, tuple[str, tuple[str, ...]]] = {
    "--set": ("the agent (AgentConfig)", ("pretrain", "finetune")),
    "--env": ("the environment protocol (EnvConfig)", ("collect", "finetune", "evaluate")),  # pretrain: its datasets'
    "--plan": ("the planner (PLANNER_KEYS)", ("collect", "evaluate")),
}


def channel_of(key: str, command: str) -> tuple[str, str] | None:
    """(the flag that sets `key` on `command`, what kind of setting it is), or None for a key of no kind."""
    from dcwm_pipeline.envs.base import EnvConfig

    if key in {f.name for f in dataclasses.fields(EnvConfig)}:
        return "--env", "an environment protocol setting"
    # Only now: the model package imports torch, which a protocol key need not wait for.
    from dcwm_pipeline.model.config import PLANNER_KEYS, AgentConfig

    if key in PLANNER_KEYS:
        return ("--plan" if command in CHANNELS["--plan"][1] else "--set"), "a planner setting"
    if key in {f.name for f in dataclasses.fields(AgentConfig)}:
        return "--set", "an agent setting"
    return None


def parse_channel(flag: str, pairs: list[str] | None, command: str) -> dict[str, Any]:
    """`key=value` pairs given with `flag` on `dcwm <command>`; a key another flag sets is one line naming that flag.

    A key of no kind passes on to the settings it is built into, whose error lists the known keys."""
    values = parse_overrides(pairs, flag)
    offered = command in CHANNELS[flag][1]
    for pair in pairs or []:
        key, _, raw = (part.strip() for part in pair.partition("="))
        hit = channel_of(key, command)
        if hit is None and offered or hit is not None and hit[0] == flag and offered:
            continue
        if hit is None:
            here = "; ".join(f"{f} KEY=VALUE sets {what}" for f, (what, cmds) in CHANNELS.items() if command in cmds)
            raise DcwmError(f"{flag} is not an option of `dcwm {command}` and {key!r} is no setting; here {here}")
        right, kind = hit
        commands = CHANNELS[right][1]
        where = "" if command in commands else f" on {', '.join(commands[:-1])} or {commands[-1]}"
        why = {"--set": " (a trained agent keeps the settings it was trained with; --plan changes how it plans)",
               "--env": " (pretrain learns the protocol its datasets were collected with)"}.get(right, "") if where else ""
        if kind == "a planner setting" and right == "--set":
            why = " (while training, the planner is part of the agent)"
        raise DcwmError(f"{key} is {kind}: use {right} {key}={raw}{where}{why}")
    return values


def to_dict(config: Any) -> dict[str, Any]:
    """A plain, YAML/JSON-friendly dict of a dataclass (tuples become lists)."""

    def plain(v: Any) -> Any:
        if isinstance(v, tuple | list):
            return [plain(x) for x in v]
        if isinstance(v, dict):
            return {k: plain(x) for k, x in v.items()}
        return v

    return {k: plain(v) for k, v in dataclasses.asdict(config).items()}


CONFIG_KINDS = {"preset": "agent", "recipe": "recipe"}  # what a name names → its folder under configs/


def config_file(kind: str, name: str) -> Path:
    """configs/<folder>/<name>.yaml of a named preset or recipe; a name is a name, never a path."""
    folder = CONFIGS_DIR / CONFIG_KINDS[kind]
    known = sorted(p.stem for p in folder.glob("*.yaml"))  # only names listed here: `../../x` names nothing
    path = folder / f"{name}.yaml"
    if name not in known or not path.resolve().is_relative_to(folder.resolve()):
        raise DcwmError(f"unknown {kind} {name!r}; choose from {', '.join(known)} (a name from configs/{folder.name}/, not a path)")
    return path


@dataclasses.dataclass(frozen=True)
class Recipe:
    """A whole pipeline's algorithm settings in one file (configs/recipe/<name>.yaml): agent keys on top of
    the size preset, and the pretrain/finetune schedule keys on top of those commands' defaults."""

    name: str
    agent: dict[str, Any]
    pretrain: dict[str, Any]
    finetune: dict[str, Any]


def load_recipe(name: str) -> Recipe:
    data = read_yaml(config_file("recipe", name))
    unknown = sorted(set(data) - {"agent", "pretrain", "finetune"})
    if unknown:
        raise DcwmError(f"recipe {name!r}: unknown section(s) {', '.join(unknown)}; use agent, pretrain, finetune")
    sections = {k: data.get(k) or {} for k in ("agent", "pretrain", "finetune")}
    for key, value in sections.items():
        if not isinstance(value, dict):
            raise DcwmError(f"recipe {name!r}: section {key!r} must be a mapping")
    return Recipe(name, **sections)


def build_with_recipe(cls: type[T], given: dict[str, Any], recipe: str, section: str) -> T:
    """A command's config in precedence order: the dataclass defaults < the recipe's `section` < `given` (flags)."""
    return build(cls, {**getattr(load_recipe(recipe), section), **given})
