"""The one flag of each kind of setting (`--set`, `--env`, `--plan`) and the one-line error for a key given with
the wrong one (docs/guide/recipes.md)."""

from __future__ import annotations

import dataclasses
from typing import Any

from dcwm_pipeline.config import parse_overrides
from dcwm_pipeline.envs.base import EnvConfig
from dcwm_pipeline.errors import DcwmError

# The one flag of each kind of setting, with the same meaning on every command that takes it (docs/guide/recipes.md):
# flag → (what it sets, the commands that take it). While training, planner keys are part of the agent
# (--set): they are what the run acts with; --plan changes how a trained agent plans.
CHANNELS: dict[str, tuple[str, tuple[str, ...]]] = {
    "--set": ("the agent (AgentConfig)", ("pretrain", "finetune")),
    "--env": ("the environment protocol (EnvConfig)", ("collect", "finetune", "evaluate")),  # pretrain: its datasets'
    "--plan": ("the planner (the agent's planner settings)", ("collect", "evaluate")),
}


def channel_of(key: str, command: str) -> tuple[str, str] | None:
    """(the flag that sets `key` on `command`, what kind of setting it is), or None for a key of no kind."""
    if key in {f.name for f in dataclasses.fields(EnvConfig)}:
        return "--env", "an environment protocol setting"
    # Only now: the agent package imports torch, which a protocol key (and `--help`) need not wait for.
    from dcwm_pipeline.agent.config import AgentConfig, planner_keys

    if key in planner_keys():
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
        why = (
            {
                "--set": " (a trained agent keeps the settings it was trained with; --plan changes how it plans)",
                "--env": " (pretrain learns the protocol its datasets were collected with)",
            }.get(right, "")
            if where
            else ""
        )
        if kind == "a planner setting" and right == "--set":
            why = " (while training, the planner is part of the agent)"
        raise DcwmError(f"{key} is {kind}: use {right} {key}={raw}{where}{why}")
    return values
