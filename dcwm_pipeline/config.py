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

CONFIGS_DIR = Path(__file__).resolve().parent.parent / "configs"


def read_yaml(path: Path) -> dict[str, Any]:
    """Read a YAML mapping; a missing or malformed file is a user error."""
    try:
        data = yaml.safe_load(Path(path).read_text())
    except FileNotFoundError:
        raise DcwmError(f"config file not found: {path}") from None
    except yaml.YAMLError as exc:
        raise DcwmError(f"config file {path} is not valid YAML: {str(exc).splitlines()[0]}") from None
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


def build(cls: type[T], values: dict[str, Any]) -> T:
    """Build a dataclass from a mapping, rejecting unknown keys with the list of known ones."""
    hints = typing.get_type_hints(cls)
    names = {f.name for f in dataclasses.fields(cls)}  # type: ignore[arg-type]
    unknown = sorted(set(values) - names)
    if unknown:
        raise DcwmError(f"unknown config key(s) {', '.join(unknown)} for {cls.__name__}; known: {', '.join(sorted(names))}")
    kwargs = {k: _coerce(v, hints[k], k) for k, v in values.items()}
    return cls(**kwargs)


def parse_overrides(pairs: list[str] | None) -> dict[str, Any]:
    """Turn `key=value` strings from `--set` into a mapping; values are parsed as YAML scalars."""
    out: dict[str, Any] = {}
    for pair in pairs or []:
        key, sep, raw = pair.partition("=")
        if not sep or not key.strip():
            raise DcwmError(f"override {pair!r} must look like key=value")
        out[key.strip()] = yaml.safe_load(raw) if raw else ""
    return out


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
