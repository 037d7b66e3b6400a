"""Push a trained agent to the Hugging Face Hub: a checkpoint's files (weights, optimiser state, state.json,
config.yaml), a model card (README.md) and the evaluation that scored it (eval_info.json) as one commit to a *model*
repository; files an earlier push left there are deleted in the same commit."""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Any

import yaml

from dcwm_pipeline.agent.checkpoint import read_checkpoint_info, resolve_checkpoint
from dcwm_pipeline.agent.hub import AGENT_FILES, CARD, EVAL_INFO, LICENSE, hub_source
from dcwm_pipeline.data.hub import _progress_bars, check_repo_id, endpoint, hub_errors, is_hub_path
from dcwm_pipeline.data.hub_push import PushResult
from dcwm_pipeline.errors import DcwmError


def read_evaluation(path: str | Path, checkpoint: Path) -> dict[str, Any]:
    """An evaluation's eval_info.json (its folder or the file), which must have scored `checkpoint`."""
    path = Path(path)
    file = path / EVAL_INFO if path.is_dir() else path
    if not file.is_file():
        raise DcwmError(f"--eval {path}: no {EVAL_INFO} there; give an evaluate run folder")
    try:
        info = json.loads(file.read_text())
    except (ValueError, UnicodeDecodeError) as exc:
        raise DcwmError(f"--eval {file} is not valid JSON ({exc.__class__.__name__})") from None
    if not isinstance(info, dict) or not isinstance(info.get("aggregate"), dict) or not info.get("checkpoint"):
        raise DcwmError(f"--eval {file} is not a checkpoint's evaluation (no aggregate, or a reference policy's)")
    scored = info["checkpoint"]
    try:
        same = resolve_checkpoint(scored) == checkpoint
    except DcwmError:  # the evaluated folder is gone (copied from another machine): trust the user
        same = True
    if not same:
        raise DcwmError(f"--eval {file} scored {scored}, not the checkpoint pushed ({checkpoint})")
    return info


def push_agent(
    path: str | Path, repo_id: str, private: bool = False, evaluation: str | Path | None = None
) -> PushResult:
    """Upload a run's last checkpoint (or a checkpoint folder) as a Hub model repository with its card."""
    from huggingface_hub import CommitOperationAdd, CommitOperationDelete, HfApi

    check_repo_id(repo_id, "agent")
    if is_hub_path(path):
        raise DcwmError("agents push takes a local run or checkpoint folder, not an hf:// agent")
    info = read_checkpoint_info(path)
    eval_info = read_evaluation(evaluation, info.path) if evaluation is not None else None
    card = agent_card(info, repo_id, eval_info, _run_config(info.path))
    operations = [CommitOperationAdd(path_in_repo=name, path_or_fileobj=str(info.path / name)) for name in AGENT_FILES]
    operations.append(CommitOperationAdd(path_in_repo=CARD, path_or_fileobj=card.encode()))
    if eval_info is not None:
        operations.append(
            CommitOperationAdd(path_in_repo=EVAL_INFO, path_or_fileobj=json.dumps(eval_info, indent=1).encode())
        )
    api = HfApi(endpoint=endpoint())
    with hub_errors("push", repo_id, kind="agent"), _progress_bars(sys.stderr.isatty()):
        api.create_repo(repo_id, repo_type="model", private=private, exist_ok=True)
        uploading = {op.path_in_repo for op in operations}
        stale = [
            p for p in api.list_repo_files(repo_id, repo_type="model") if p not in uploading and p != ".gitattributes"
        ]
        operations += [CommitOperationDelete(path_in_repo=p) for p in stale]
        commit = api.create_commit(
            repo_id, operations, repo_type="model", commit_message=f"dcwm: agent for {info.env_id} (step {info.step})"
        )
    return PushResult(repo_id, f"{endpoint()}/{repo_id}", commit.oid, "", sorted(uploading), sorted(stale))


def _run_config(checkpoint: Path) -> dict[str, Any]:
    """The resolved config.yaml of the run a checkpoint belongs to ({} for a lone checkpoint folder)."""
    file = checkpoint.parent.parent / "config.yaml"
    try:
        config = yaml.safe_load(file.read_text()) if file.is_file() else {}
    except (yaml.YAMLError, UnicodeDecodeError):
        return {}
    return config if isinstance(config, dict) else {}


def _local_checkpoint(path: str) -> Path:
    """The checkpoint folder a run started from, when it is still on this machine (else a path with no config)."""
    if is_hub_path(path):
        return Path()
    try:
        return resolve_checkpoint(path)
    except DcwmError:
        return Path()


def _commands(run: dict[str, Any]) -> list[str]:
    """The commands that made the run, rebuilt from its resolved config (every value is in config.yaml)."""
    command = run.get("command")
    if command == "pretrain":
        p = run.get("pretrain", {})
        datasets = " ".join(
            f"--dataset {hub_source(d['path']) or Path(d['path']).name}" for d in run.get("datasets", [])
        )
        return [
            f"dcwm pretrain {datasets} --recipe {p.get('recipe')} --preset {p.get('preset')} --seed {p.get('seed')}"
        ]
    if command == "finetune":
        f = run.get("finetune", {})
        start = (
            "--from-scratch"
            if f.get("from_scratch")
            else f"--checkpoint {hub_source(f.get('checkpoint', '')) or f.get('checkpoint')}"
        )
        earlier = (
            _commands(_run_config(_local_checkpoint(f["checkpoint"])))
            if f.get("checkpoint") and not f.get("from_scratch")
            else []
        )
        return [
            *earlier,
            f"dcwm finetune {start} --task {f.get('task')} --steps {f.get('steps')} --seed {f.get('seed')}",
        ]
    return []


def agent_card(info: Any, repo_id: str, eval_info: dict[str, Any] | None, run: dict[str, Any]) -> str:
    """README.md for a Hub agent: YAML front matter the Hub indexes (tags, datasets, the evaluation as a
    model-index), then what it is, how to use it, how well it does and what it learned from."""
    cfg, env_id = info.config, info.env_id
    suite, _, task = env_id.partition("/")
    hub_datasets = [s for s in (hub_source(d.get("path", "")) for d in info.datasets) if s]
    env_steps = int(info.extra.get("env_steps", 0))
    meta: dict[str, Any] = {
        "library_name": "dcwm",
        "license": LICENSE,
        "pipeline_tag": "reinforcement-learning",
        "tags": [
            "dcwm",
            "reinforcement-learning",
            "robotics",
            "model-based-reinforcement-learning",
            "world-model",
            {"mw": "metaworld", "dmc": "dm-control"}.get(suite, suite),
            task,
        ],
    }
    if hub_datasets:
        meta["datasets"] = sorted({s[len("hf://") :].partition("@")[0] for s in hub_datasets})
    agg = (eval_info or {}).get("aggregate")
    if agg:
        meta["model-index"] = [
            {
                "name": repo_id.split("/")[1],
                "results": [
                    {
                        "task": {"type": "reinforcement-learning", "name": "Reinforcement learning"},
                        "dataset": {"type": env_id, "name": env_id},
                        "metrics": [
                            {"type": k, "name": k, "value": round(float(agg[k]), 4)}
                            for k in ("success_any", "success_final", "return_mean")
                            if k in agg
                        ],
                    }
                ],
            }
        ]
    acts = f"planning with {cfg.planner.name.upper()} on expected codes" if cfg.plan else "with its prior policy"
    lines = [
        "---",
        yaml.safe_dump(meta, sort_keys=False).strip(),
        "---",
        "",
        f"# {repo_id}",
        "",
        f"A DCWM agent (Discrete Codebook World Model; it acts {acts}) for **{env_id}**, trained with dcwm: "
        f"observation size {info.obs_dim}, action size {info.act_dim}.",
        "",
        "| | |",
        "|---|---|",
        f"| task | {env_id} |",
        *(
            [
                f"| tasks (a multi-task agent) | {len(info.tasks)}: {', '.join(info.tasks.ids)}; task embedding of "
                f"{info.tasks.embedding_dim} |"
            ]
            if getattr(info, "tasks", None) is not None
            else []
        ),
        f"| recipe / preset | {cfg.recipe} / {cfg.preset} |",
        f"| online env steps | {env_steps:,}" + (" (pretrained offline only)" if not env_steps else "") + " |",
        f"| checkpoint | step {info.step} |",
        "",
        "## Use",
        "",
        "```bash",
        f"dcwm evaluate --checkpoint hf://{repo_id} --episodes 20 --videos 2",
        f"dcwm finetune --checkpoint hf://{repo_id} --steps 3000",
        f"dcwm collect --policy agent:hf://{repo_id} --task {env_id} --episodes 10",
        "```",
        "",
        "```python",
        "from dcwm_pipeline.agent import load_agent",
        f'agent = load_agent("hf://{repo_id}")   # add @REVISION for a branch, tag or commit',
        'action = agent.act(obs)   # its own way (config `plan`); mode="mppi" plans, mode="policy" the prior alone',
        "```",
        "",
        "## Evaluation",
        "",
    ]
    if agg:
        protocol = eval_info.get("protocol", {})
        seeds = protocol.get("seeds", ["?", "?"])
        ci = agg.get("success_any_ci95", [None, None])
        lines += [
            f"`dcwm evaluate`, {agg.get('episodes')} episodes on seeds {seeds[0]}–{seeds[-1]} (never in the training "
            f"data), acting with `{eval_info.get('mode')}`:",
            "",
            "| policy | success_any | success_final | return |",
            "|---|---|---|---|",
            f"| this agent | {agg['success_any']:.0%}"
            + (f" (95 % CI {ci[0]:.0%}–{ci[1]:.0%})" if None not in ci else "")
            + f" | {agg['success_final']:.0%} | {agg['return_mean']:.1f} ± {agg.get('return_std', 0):.1f} |",
        ]
        for name, base in (eval_info.get("baselines") or {}).items():
            lines.append(
                f"| {name}, same seeds | {base['success_any']:.0%} | {base['success_final']:.0%} | "
                f"{base['return_mean']:.1f} |"
            )
    else:
        lines.append(
            "Not evaluated when pushed (`dcwm agents push RUN USER/NAME --eval <evaluate run>` adds an evaluation)."
        )
    lines += ["", "## Data", ""]
    if info.datasets:
        lines += ["| dataset | episodes | steps | sha256 |", "|---|---|---|---|"]
        lines += [
            f"| {hub_source(d.get('path', '')) or Path(d.get('path', '')).name} | {d.get('episodes')} | "
            f"{d.get('steps')} | `{d.get('sha256', '')}` |"
            for d in info.datasets
        ]
    else:
        lines.append("None offline: trained online from scratch.")
    commands = _commands(run)
    lines += ["", "## How it was made", ""]
    if commands:
        lines += [
            "Rebuilt from the run's resolved `config.yaml` (every setting is in `config.yaml` beside the weights):",
            "",
            "```bash",
            *commands,
            "```",
        ]
    else:
        lines.append("A checkpoint folder pushed without its run folder: its settings are in `config.yaml`.")
    return "\n".join(lines) + "\n"
