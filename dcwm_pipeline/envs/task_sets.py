"""Task ids and MetaWorld's own task sets (mt10, mt50, ml10/ml45 train/test): what `--tasks` takes on `evaluate` and
`sweep`, resolved to canonical task ids in one place."""

from __future__ import annotations

from dcwm_pipeline.errors import DcwmError


def task_sets() -> dict[str, list[str]]:
    """MetaWorld's own benchmark task sets, read from the `metaworld` package: mt10, mt50 (= all), ml10/ml45
    train/test."""
    from metaworld import env_dict

    sets = {"mt10": list(env_dict.MT10_V3), "mt50": list(env_dict.MT50_V3), "all": list(env_dict.MT50_V3)}
    for name, split in (("ml10", env_dict.ML10_V3), ("ml45", env_dict.ML45_V3)):
        for part in ("train", "test"):
            sets[f"{name}-{part}"] = list(split[part])
    return {k: [f"mw/{t}" for t in v] for k, v in sets.items()}


def task_groups(items: list[str] | tuple[str, ...]) -> list[tuple[str, tuple[str, ...]]]:
    """Task ids and set names → (group, canonical task ids) in order, as lerobot-eval groups them: a set is one group
    (its name), a task id its own group. A task already named earlier is not repeated; an unknown one is one line."""
    from dcwm_pipeline.envs import parse_env_id

    sets = None
    seen: list[str] = []
    groups: list[tuple[str, tuple[str, ...]]] = []
    for item in items:
        name = str(item).strip()
        if not name:
            continue
        if "/" not in name:
            sets = sets or task_sets()
            if name.lower() not in sets:
                raise DcwmError(
                    f"unknown task or task set {name!r}: give mw/<task>, dmc/<domain>-<task> or one of "
                    f"{', '.join(sets)}"
                )
            group, ids = name.lower(), sets[name.lower()]
        else:
            prefix, task = parse_env_id(name)
            group = f"{prefix}/{task}"
            ids = [group]
        new = tuple(t for t in ids if t not in seen)
        seen += new
        if new:
            groups.append((group, new))
    return groups


def resolve_tasks(
    items: list[str] | tuple[str, ...], what: str = "--tasks (e.g. mw/reach-v3,mw/push-v3 or mt10)"
) -> tuple[str, ...]:
    """Task ids and set names → canonical task ids, in order, each once; none or an unknown one is a one-line error."""
    out = tuple(t for _, ids in task_groups(items) for t in ids)
    if not out:
        raise DcwmError(f"no tasks: give {what}")
    return out
