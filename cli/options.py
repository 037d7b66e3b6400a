"""A command's options built from its settings class: each option is declared once, on its dataclass field
(`setting(…, help=…)`, dcwm_pipeline.config.Flag), and becomes a Typer option here.

Every option defaults to None, "not given", so the dataclass (or a recipe, or a checkpoint) holds each default once;
`--help` says the default by reading it from the class. A channel flag (`--set`, `--env`, `--plan`) the command
does not take is a hidden option whose use is one line naming the right one (dcwm_pipeline.channels)."""

from __future__ import annotations

import dataclasses
import functools
import inspect
import types
import typing
from collections.abc import Callable
from pathlib import Path
from typing import Any

import typer

from dcwm_pipeline.channels import CHANNELS, parse_channel
from dcwm_pipeline.config import Flag

from .common import default_of, key_values, split_list, user_errors

CLI_TYPES = {"path": Path, "repeat": list[str], "csv": str, "keyvalue": list[str], "channel": list[str]}
WRONG_CHANNEL = "Not an option here: names the right one."


def flag_names(f: dataclasses.Field) -> tuple[str, ...]:
    flag: Flag = f.metadata["flag"]
    return flag.names or (f"--{f.name.replace('_', '-')}",)


def long_name(names: tuple[str, ...]) -> str:
    """The flag a message names: the first long name, without a `/--no-…` negative."""
    return next(n for n in names if n.startswith("--")).split("/")[0]


def help_text(cls: type, f: dataclasses.Field) -> str:
    """The option's help, its `{default}`/`{field}` placeholders filled from the class's defaults, then
    "(default: …)." unless it says its default itself or the default is None, False or empty."""
    flag: Flag = f.metadata["flag"]
    defaults = _defaults(cls)
    text = flag.help.format(default=defaults.get(f.name), **defaults)
    default = _default(f) if _has_default(f) else None
    if "(default" in text or default is None or default is False or isinstance(default, tuple | dict) and not default:
        return text
    return f"{text} (default: {defaults[f.name]})."


def _default(f: dataclasses.Field) -> Any:
    return f.default_factory() if f.default_factory is not dataclasses.MISSING else f.default


@functools.cache
def _defaults(cls: type) -> dict[str, str]:
    """Every defaulted field's default as --help shows it, read once per class."""
    return {g.name: default_of(cls, g.name) for g in dataclasses.fields(cls) if _has_default(g)}


def _has_default(f: dataclasses.Field) -> bool:
    return f.default is not dataclasses.MISSING or f.default_factory is not dataclasses.MISSING


def _value_type(annotation: Any) -> Any:
    """int, float, str or bool from a field's annotation (`X | None` → X)."""
    if typing.get_origin(annotation) in (typing.Union, types.UnionType):
        annotation = next(a for a in typing.get_args(annotation) if a is not type(None))
    if annotation not in (int, float, str, bool):
        raise TypeError(f"a field of type {annotation} needs a kind other than value")
    return annotation


def _convert(flag: Flag, names: tuple[str, ...], raw: Any, command: str) -> Any:
    """The given text as the field's value; None when the option was not given."""
    if raw is None or flag.kind in ("repeat", "keyvalue") and not raw:
        return None
    if flag.kind == "path":
        return str(raw)
    if flag.kind == "repeat":
        return tuple(raw)
    if flag.kind == "csv":
        return split_list(raw)
    if flag.kind == "keyvalue":
        return key_values(long_name(names), raw)
    if flag.kind == "channel":
        return parse_channel(long_name(names), raw, command)
    return raw


def settings_command(cls: type, command: str) -> Callable[[Callable[[dict[str, Any]], Any]], Callable[..., Any]]:
    """Decorate `body(given)` into the Typer command `dcwm <command>`: one option per field of `cls` that has a
    `Flag`, in field order; `given` holds the values a user gave, converted to the fields' types."""
    hints = typing.get_type_hints(cls)
    fields = [f for f in dataclasses.fields(cls) if "flag" in f.metadata]
    taken = {long_name(flag_names(f)) for f in fields}
    wrong = [flag for flag, (_, commands) in CHANNELS.items() if command not in commands and flag not in taken]

    def decorate(body: Callable[[dict[str, Any]], Any]) -> Callable[..., Any]:
        params, annotations = [], {}
        for f in fields:
            flag: Flag = f.metadata["flag"]
            kind = CLI_TYPES.get(flag.kind) or _value_type(hints[f.name])
            option = typer.Option(
                ... if flag.required else None, *flag_names(f), help=help_text(cls, f), hidden=flag.hidden
            )
            params.append(inspect.Parameter(f.name, inspect.Parameter.KEYWORD_ONLY, default=option, annotation=kind))
            annotations[f.name] = kind
        for flag in wrong:
            name = f"wrong_{flag.lstrip('-')}"
            params.append(
                inspect.Parameter(
                    name,
                    inspect.Parameter.KEYWORD_ONLY,
                    annotation=list[str],
                    default=typer.Option(None, flag, hidden=True, help=WRONG_CHANNEL),
                )
            )
            annotations[name] = list[str]

        def run(**options: Any) -> Any:
            for flag in wrong:  # one line naming the flag that sets the key, before anything else
                parse_channel(flag, options.pop(f"wrong_{flag.lstrip('-')}"), command)
            given = {}
            for f in fields:
                value = _convert(f.metadata["flag"], flag_names(f), options[f.name], command)
                if value is not None:
                    given[f.name] = value
            return body(given)

        run.__signature__ = inspect.Signature(params)  # type: ignore[attr-defined]
        run.__annotations__ = annotations
        run.__name__, run.__qualname__, run.__doc__ = body.__name__, body.__qualname__, body.__doc__
        run.__module__ = body.__module__
        return user_errors(run)

    return decorate
