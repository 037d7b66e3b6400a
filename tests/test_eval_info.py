"""eval_info.json is a superset of what `lerobot-eval` writes; the keys are read from the installed lerobot's own
eval script, so a lerobot that changes them fails here rather than in a user's reader."""

from __future__ import annotations

import ast
import importlib.util
import json
import math
from pathlib import Path

from dcwm_pipeline.evaluation.evaluate import EvaluateConfig, evaluate


def _keys(node: ast.AST) -> list[str]:
    assert isinstance(node, ast.Dict), ast.dump(node)
    return [k.value for k in node.keys if isinstance(k, ast.Constant)]


def lerobot_eval_keys() -> dict[str, list[str]]:
    """The dict keys lerobot's eval_policy / eval_policy_all build, by where they appear in its source."""
    source = Path(importlib.util.find_spec("lerobot.scripts.lerobot_eval").origin).read_text()
    tree = ast.parse(source)
    funcs = {f.name: f for f in tree.body if isinstance(f, ast.FunctionDef)}
    found: dict[str, list[str]] = {}
    for node in ast.walk(
        funcs["eval_policy"]
    ):  # the single-env summary: info = {"per_episode": [...], "aggregated": {...}}
        if isinstance(node, ast.Assign) and isinstance(node.targets[0], ast.Name) and node.targets[0].id == "info":
            found["info"] = _keys(node.value)
            for key, value in zip(node.value.keys, node.value.values):
                found[key.value] = _keys(value.elt if isinstance(value, ast.ListComp) else value)
        if (
            isinstance(node, ast.Assign)
            and isinstance(node.targets[0], ast.Subscript)
            and node.targets[0].value.id == "info"
        ):
            found["info"].append(node.targets[0].slice.value)  # info["video_paths"] = ...
    for node in ast.walk(funcs["eval_policy_all"]):  # what eval_main writes: per_task, per_group, overall
        if isinstance(node, ast.Return) and isinstance(node.value, ast.Dict):
            found["all"] = _keys(node.value)
        if isinstance(node, ast.Assign) and isinstance(node.value, ast.Dict):
            target = node.targets[0]
            name = target.id if isinstance(target, ast.Name) else target.value.id
            found[name] = _keys(node.value)  # overall_agg, groups_aggregated[group]
        if (
            isinstance(node, ast.Call)
            and isinstance(node.func, ast.Attribute)
            and node.func.attr == "append"
            and isinstance(node.func.value, ast.Name)
            and node.func.value.id == "per_task_infos"
        ):
            found["per_task_infos"] = _keys(node.args[0])
    metrics = next(c for c in tree.body if isinstance(c, ast.ClassDef) and c.name == "TaskMetrics")
    found["metrics"] = [a.target.id for a in metrics.body if isinstance(a, ast.AnnAssign)]
    return found


def test_lerobot_keys_are_read_from_its_source():
    keys = lerobot_eval_keys()
    assert {"per_episode", "aggregated", "video_paths"} <= set(keys["info"])
    assert set(keys["all"]) == {"per_task", "per_group", "overall"}
    assert {"avg_sum_reward", "avg_max_reward", "pc_success", "n_episodes", "video_paths"} <= set(keys["overall_agg"])


def test_eval_info_is_a_superset_of_lerobot_eval_info(tmp_path):
    info = evaluate(
        EvaluateConfig(
            task="mw/reach-v3",
            policy="scripted",
            episodes=2,
            videos=1,
            video_size=32,
            out=str(tmp_path / "ev"),
            env={"max_env_steps": 40},
        )
    )
    data = json.loads((tmp_path / "ev" / "eval_info.json").read_text())
    keys = lerobot_eval_keys()
    assert set(data) >= set(keys["info"]) | set(keys["all"]) | {"task", "mode", "protocol", "episodes", "aggregate"}
    assert set(data["aggregated"]) >= set(keys["aggregated"])
    assert set(data["overall"]) >= set(keys["overall_agg"])
    (group,) = data["per_group"].values()
    assert set(group) >= set(keys["groups_aggregated"])
    (task,) = data["per_task"]
    assert set(task) >= set(keys["per_task_infos"]) and set(task["metrics"]) >= set(keys["metrics"])
    assert task["task_group"] == "mw/reach-v3" and task["task_id"] == 0 and list(data["per_group"]) == ["mw/reach-v3"]

    # the same meanings: sums and maxima of the per-step rewards, success at any step in percent, one path per video
    episodes, per_episode = data["episodes"], data["per_episode"]
    assert [set(e) >= set(keys["per_episode"]) for e in per_episode] == [True, True]
    assert [e["episode_ix"] for e in per_episode] == [0, 1] and [e["seed"] for e in per_episode] == [
        e["seed"] for e in episodes
    ]
    assert [e["sum_reward"] for e in per_episode] == [e["return"] for e in episodes]
    assert all(0 < e["max_reward"] <= e["sum_reward"] for e in per_episode)
    assert [e["success"] for e in per_episode] == [e["success_any"] for e in episodes]
    overall = data["overall"]
    assert overall["n_episodes"] == 2 and overall["pc_success"] == 100 * data["aggregate"]["success_any"]
    assert math.isclose(overall["avg_sum_reward"], data["aggregate"]["return_mean"])
    assert math.isclose(overall["avg_max_reward"], sum(e["max_reward"] for e in per_episode) / 2)
    assert overall["eval_s"] > 0 and math.isclose(overall["eval_ep_s"], overall["eval_s"] / 2)
    assert data["video_paths"] == overall["video_paths"] == [str(tmp_path / "ev" / episodes[0]["video"])]
    assert Path(data["video_paths"][0]).stat().st_size > 0 and info["overall"] == overall
