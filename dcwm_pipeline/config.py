"""Frozen dataclass configs built from YAML files in `configs/`, with `key=value` overrides."""

from __future__ import annotations

import dataclasses
import math
import types
import typing
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any, ClassVar, TypeVar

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
        raise DcwmError(
            f"cannot read config file {path}: {getattr(exc, 'strerror', None) or 'not UTF-8 text'}"
        ) from None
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


class Settings:
    """The base of every settings dataclass: its values are checked against its fields' metadata (`setting`) when
    it is built, in one place (`check_values`). `KIND` says what its keys are and where a user sets them, for the
    error that names the right place of a key given in the wrong one; `CHANNEL` how a key is named to a user."""

    KIND: ClassVar[str] = "a setting"
    CHANNEL: ClassVar[str] = "flag"  # "flag": --key-name; "--set" / "--env": key (--set key=…)

    def __post_init__(self) -> None:
        check_values(self)


SEED_MAX = 2**32 - 1
BIG = 10**9


@dataclasses.dataclass(frozen=True)
class Flag:
    """What a settings field is to a user, declared once on the field (`setting(…, help=…)`): a command's settings
    class builds its flags from these (cli/options.py), and the docs' settings reference is read from them (the
    `--set` / `--plan` keys of AgentConfig and the planners' configs, docs/hooks.py).

    `help` may name defaults as `{default}` (the field's) or `{field_name}` (another field's); without "(default"
    in it, "(default: …)." follows, read from the class, unless the default is None, False or empty. `names`: the
    option's names (default `--field-name`). `kind`: how the given text becomes the field's value: value, path, repeat
    (the option repeated → a tuple), csv (comma-separated → a tuple), keyvalue (KEY=VALUE pairs → a dict) or channel
    (`--set`/`--env`/`--plan` pairs, dcwm_pipeline.channels)."""

    help: str
    names: tuple[str, ...] = ()
    kind: str = "value"
    hidden: bool = False
    required: bool = False


def setting(
    default: Any = dataclasses.MISSING,
    *,
    low: float | None = None,
    high: float = BIG,
    low_open: bool = False,
    choices: tuple[str, ...] | None = None,
    factory: Callable[[], Any] | None = None,
    help: str | None = None,
    names: tuple[str, ...] = (),
    kind: str = "value",
    hidden: bool = False,
    required: bool = False,
) -> Any:
    """A dataclass field with the values it may take: a number in [low, high] (low excluded with `low_open`) or one
    of `choices`. Far outside its range a value is a typo or hostile (`--seed -1`, a batch of 10¹⁰, a 10¹² latent).
    With `help`, it is also a command-line option (`Flag`: the other keywords after `help`)."""
    metadata: dict[str, Any] = {}
    if low is not None:
        metadata["range"] = (low, high, low_open)
    if choices is not None:
        metadata["choices"] = tuple(choices)
    if help is not None:
        metadata["flag"] = Flag(help, tuple(names), kind, hidden, required)
    if factory is not None:
        return dataclasses.field(default_factory=factory, metadata=metadata)
    return dataclasses.field(default=default, metadata=metadata)


def belongs_elsewhere(keys: list[str], others: Sequence[type]) -> str:
    """'; x is an environment protocol setting (…)' for the unknown keys one of the `others` settings classes has."""
    notes = []
    for other in others:
        names = {f.name for f in dataclasses.fields(other)}
        hits = [k for k in keys if k in names]
        if hits:
            notes.append(f"{', '.join(hits)} {'is' if len(hits) == 1 else 'are'} {other.KIND}")
    return "".join(f"; {note}" for note in notes)


def build(cls: type[T], values: dict[str, Any], others: Sequence[type] = ()) -> T:
    """Build a dataclass from a mapping, rejecting unknown keys with the list of known ones (and, for a key of one
    of the `others` settings classes, where it belongs)."""
    hints = typing.get_type_hints(cls)
    names = {f.name for f in dataclasses.fields(cls)}  # type: ignore[arg-type]
    unknown = sorted(set(values) - names)
    if unknown:
        raise DcwmError(
            f"unknown config key(s) {', '.join(unknown)} for {cls.__name__}{belongs_elsewhere(unknown, others)}; "
            f"known: {', '.join(sorted(names))}"
        )
    kwargs = {k: _coerce(v, hints[k], k) for k, v in values.items()}
    return check_values(cls(**kwargs))


def setting_label(cls: type, key: str) -> str:
    channel = getattr(cls, "CHANNEL", "flag")
    if channel == "flag":
        return f"--{key.replace('_', '-')}"
    return f"{key} ({channel} {key}=…)"


def check_values(config: T) -> T:
    """Every field of `config` with a range (`setting`) in it, finite, and an int where an int is meant; every field
    with choices one of them."""
    for f in dataclasses.fields(config):  # type: ignore[arg-type]
        value = getattr(config, f.name)
        if value is None:
            continue
        label = setting_label(type(config), f.name)
        if "choices" in f.metadata and value not in f.metadata["choices"]:
            raise DcwmError(f"{label} must be one of {', '.join(f.metadata['choices'])}, got {value!r}")
        if "range" not in f.metadata:
            continue
        lo, hi, lo_open = f.metadata["range"]
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise DcwmError(f"{label} must be a number, got {value!r}")
        if not math.isfinite(value):
            raise DcwmError(f"{label} must be a finite number, got {value}")
        if value < lo or value > hi or (lo_open and value == lo):
            high = hi if isinstance(hi, int) else format(hi, "g")
            rule = (
                (f"> {lo:g}" if lo_open else f"≥ {lo:g}")
                if hi == BIG
                else f"in {'(' if lo_open else '['}{lo:g}, {high}]"
            )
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
        raise DcwmError(
            f"unknown {kind} {name!r}; choose from {', '.join(known)} (a name from configs/{folder.name}/, not a path)"
        )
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


def build_with_recipe(cls: type[T], given: dict[str, Any], recipe: str, section: str, others: Sequence[type] = ()) -> T:
    """A command's config in precedence order: the dataclass defaults < the recipe's `section` < `given` (flags)."""
    return build(cls, {**getattr(load_recipe(recipe), section), **given}, others)
