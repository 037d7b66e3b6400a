"""Environments behind one interface: `make_env("mw/reach-v3")`, `make_env("dmc/walker-walk")`."""

from __future__ import annotations

import difflib
from typing import Any

from dcwm_pipeline.config import CONFIGS_DIR, build, read_yaml
from dcwm_pipeline.envs.base import Env, EnvConfig, EnvSpec, StepResult
from dcwm_pipeline.envs.rendering import configure_headless_gl
from dcwm_pipeline.errors import DcwmError

configure_headless_gl()  # before anything imports mujoco

SUITES = {"mw": "metaworld", "dmc": "dmc"}

__all__ = ["Env", "EnvConfig", "EnvSpec", "StepResult", "make_env", "parse_env_id", "list_tasks", "load_env_config"]


def list_tasks(prefix: str) -> list[str]:
    """Task names of one suite prefix ('mw' or 'dmc')."""
    if prefix == "mw":
        from dcwm_pipeline.envs.metaworld_env import task_names
    else:
        from dcwm_pipeline.envs.dmcontrol_env import task_names
    return task_names()


def parse_env_id(env_id: str) -> tuple[str, str]:
    """Split and check 'mw/reach-v3' → ('mw', 'reach-v3'); 'mw/reach' is accepted as 'reach-v3'."""
    prefix, sep, task = env_id.partition("/")
    if not sep or prefix not in SUITES or not task:
        raise DcwmError(
            f"unknown environment {env_id!r}: use mw/<task> (e.g. mw/reach-v3) or dmc/<domain>-<task> (e.g. "
            "dmc/walker-walk)"
        )
    tasks = list_tasks(prefix)
    if prefix == "mw" and task not in tasks and f"{task}-v3" in tasks:
        task = f"{task}-v3"
    if task not in tasks:
        close = difflib.get_close_matches(task, tasks, n=3)
        hint = (
            f"; did you mean {', '.join(f'{prefix}/{c}' for c in close)}?"
            if close
            else f"; {len(tasks)} tasks, see `dcwm doctor --tasks`"
        )
        raise DcwmError(f"unknown task {env_id!r}{hint}")
    return prefix, task


def load_env_config(
    prefix: str, overrides: dict[str, Any] | None = None, trained: dict[str, Any] | None = None
) -> EnvConfig:
    """The protocol, lowest first: the suite's default (configs/env/<suite>.yaml) < the one a checkpoint was
    fine-tuned in (`trained`) < `overrides` (--env)."""
    values = read_yaml(CONFIGS_DIR / "env" / f"{SUITES[prefix]}.yaml")
    values.update(trained or {})
    values.update(overrides or {})
    return build(EnvConfig, values)


def make_env(env_id: str, config: EnvConfig | None = None, **overrides: Any) -> Env:
    """Build an environment by id with the suite's default protocol (or `config`) plus overrides."""
    prefix, task = parse_env_id(env_id)
    if config is None:
        config = load_env_config(prefix, overrides)
    elif overrides:
        raise ValueError("pass either config or overrides, not both")
    if prefix == "mw":
        from dcwm_pipeline.envs.metaworld_env import MetaWorldEnv

        return MetaWorldEnv(task, config)
    from dcwm_pipeline.envs.dmcontrol_env import DMControlEnv

    return DMControlEnv(task, config)
