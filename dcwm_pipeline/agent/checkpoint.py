"""The agent's save format: safetensors weights + JSON/YAML state, written atomically; loading never unpickles.

    <run>/checkpoints/<step>/model.safetensors      model parameters and buffers
                            /optim.safetensors      optimiser tensors and the torch generator state
                            /state.json             step, optimiser structure, numpy RNG, datasets, extra
                            /config.yaml            agent config + environment sizes (human-readable)
                            /replay.safetensors     (optional) replay arrays, for online runs
    <run>/checkpoints/last -> <step>                 a symlink swapped atomically

state.json carries `format_version` (FORMAT_VERSION; checkpoints without one are format 1, whose config.yaml
gives the planner's settings flat): a checkpoint from a newer format is refused in one line, older ones load.
A multi-task agent's checkpoint is format 3: state.json and config.yaml also hold its task vocabulary (`tasks`:
the embedding size and, in embedding order, each task's id, sizes and pretraining transitions), and the weights a
`task_emb.weight`. A single-task agent's is written as format 2, as before multi-task agents existed.

One door in: `read_checkpoint_info(path)` takes a run folder, a checkpoint folder or `hf://USER/NAME[@REV]`, reads
and checks every field once, and returns the `CheckpointInfo` a command passes down: what it checks (`check_fits`,
`check_acts_for`, `check_resumable`), its replay buffer (`replay_arrays`), and the agent built from it
(agent.agent.load_checkpoint / load_agent, which take it as well as a path).
"""

from __future__ import annotations

import json
import math
import os
import shutil
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import torch
import yaml
from safetensors import SafetensorError
from safetensors.numpy import load_file as load_numpy
from safetensors.numpy import save_file as save_numpy
from safetensors.torch import load_file, save_file

from dcwm_pipeline.agent.config import AgentConfig, agent_config
from dcwm_pipeline.agent.hub import resolve_agent
from dcwm_pipeline.agent.tasks import TaskVocabulary
from dcwm_pipeline.config import build, to_dict, yaml_error
from dcwm_pipeline.data import schema
from dcwm_pipeline.data.hub import is_hub_path
from dcwm_pipeline.envs.base import EnvConfig, EnvSpec
from dcwm_pipeline.errors import DcwmError, short

if TYPE_CHECKING:  # the agent is built from a checkpoint in agent.py, above this module
    from dcwm_pipeline.agent.agent import DCWMAgent

# 3: a multi-task agent's task vocabulary (`tasks`); 2: the planner's settings nested in config.yaml's agent
# (`planner: {name: mppi, …}`); 1: flat, and no version field. A single-task agent is still written as 2.
FORMAT_VERSION = 3
SINGLE_TASK_FORMAT = 2


@dataclass
class CheckpointInfo:
    """What a checkpoint says about itself besides the weights."""

    path: Path
    step: int
    env_id: str
    obs_dim: int
    act_dim: int
    config: AgentConfig
    datasets: list[dict[str, Any]] = field(default_factory=list)
    extra: dict[str, Any] = field(default_factory=dict)  # loop state: RNG, counters, …
    # The environment protocol (EnvConfig) the agent was fine-tuned in; {} for a pretrained one (the suite's
    # configs/env/ default). Later stages start from it: finetune, collect --policy agent:…, evaluate
    # (docs/guide/finetune-evaluate.md).
    env: dict[str, Any] = field(default_factory=dict)
    tasks: TaskVocabulary | None = None  # a multi-task agent's vocabulary; None: a single-task agent (of env_id)

    @property
    def own_tasks(self) -> tuple[str, ...]:
        """The tasks it acts for when none is named: a multi-task pretrained agent's vocabulary; an agent fine-tuned
        online (or a single-task one), the task of env_id."""
        if self.tasks is not None and "env_steps" not in self.extra:
            return self.tasks.ids
        return (self.env_id,)

    # What a command checks of the checkpoint it opened, on the one reading of it (`read_checkpoint_info`).
    def check_fits(self, spec: EnvSpec, given: str | Path | None = None) -> None:
        """Its agent acts in `spec`'s environment only if its observation and action sizes are the env's."""
        check_sizes(f"checkpoint {given or self.path}", self.obs_dim, self.act_dim, spec)

    def check_acts_for(self, task: str, given: str | Path | None = None) -> None:
        """A multi-task checkpoint acts for the tasks of its vocabulary only (fine-tuning adds one)."""
        if self.tasks is not None and task not in self.tasks:
            raise DcwmError(
                f"checkpoint {given or self.path} learned {len(self.tasks)} tasks, not {task} "
                f"({', '.join(self.tasks.ids[:5])}{', …' if len(self.tasks) > 5 else ''}); fine-tune it for {task} "
                f"first (dcwm finetune --checkpoint … --task {task})"
            )

    def check_resumable(self, run_dir: str | Path) -> CheckpointInfo:
        """The last checkpoint of a fine-tuning run holds the loop's counters (env_steps, episode, …)."""
        missing = [
            k
            for k in ("env_steps", "episode", "next_eval", "next_checkpoint", "stats_set", "numpy_rng")
            if k not in self.extra
        ]
        if missing:
            raise DcwmError(f"{run_dir} holds no fine-tuning run to resume (its checkpoint lacks {', '.join(missing)})")
        return self

    def replay_arrays(self) -> dict[str, np.ndarray] | None:
        """The online buffer saved with it (None when it has none), checked against the schema."""
        f = self.path / "replay.safetensors"
        if not f.exists():
            return None
        try:
            arrays = load_numpy(str(schema.regular_file(f, "a checkpoint file")))
        except (SafetensorError, OSError, ValueError) as exc:
            raise DcwmError(f"{f} is not a readable replay buffer ({type(exc).__name__}: {short(exc)})") from None
        schema.replay_arrays(arrays, self.obs_dim, self.act_dim, str(f))
        return arrays


def _optim_to_flat(name: str, optim: torch.optim.Optimizer) -> tuple[dict[str, torch.Tensor], dict[str, Any]]:
    sd = optim.state_dict()
    tensors, meta = {}, {"param_groups": sd["param_groups"], "state": {}}
    for idx, state in sd["state"].items():
        meta["state"][str(idx)] = {}
        for key, value in state.items():
            if torch.is_tensor(value):
                tensors[f"{name}/{idx}/{key}"] = value.detach().cpu().contiguous()
                meta["state"][str(idx)][key] = "tensor"
            else:
                meta["state"][str(idx)][key] = value
    return tensors, meta


def _optim_from_flat(
    name: str, optim: torch.optim.Optimizer, tensors: dict[str, torch.Tensor], meta: dict[str, Any]
) -> None:
    state = {}
    for idx, entries in meta["state"].items():
        state[int(idx)] = {k: tensors[f"{name}/{idx}/{k}"] if v == "tensor" else v for k, v in entries.items()}
    params = [p for group in optim.param_groups for p in group["params"]]
    for idx, entries in state.items():  # torch loads any tensor; a wrong shape would fail at the next step
        if idx >= len(params):
            raise DcwmError(f"optimiser {name} has state for parameter {idx}, the model has {len(params)}")
        for key, value in entries.items():
            if torch.is_tensor(value) and value.dim() > 0 and value.shape != params[idx].shape:
                raise DcwmError(
                    f"optimiser {name} state {idx}/{key} has shape {tuple(value.shape)}, its parameter "
                    f"{tuple(params[idx].shape)}"
                )
    how = [{k: g[k] for k in ("fused", "foreach") if k in g} for g in optim.param_groups]
    optim.load_state_dict({"state": state, "param_groups": meta["param_groups"]})
    for group, kept in zip(
        optim.param_groups, how, strict=True
    ):  # hyperparameters from the file, the kernels from here
        group.update(kept)


def save_checkpoint(
    run_dir: Path,
    step: int,
    agent: DCWMAgent,
    env_id: str,
    datasets: list[dict[str, Any]],
    extra: dict[str, Any] | None = None,
    replay: dict[str, np.ndarray] | None = None,
    env: dict[str, Any] | None = None,
) -> Path:
    """Write checkpoints/<step>/ via a temporary folder and rename, then point `last` at it."""
    root = Path(run_dir) / "checkpoints"
    root.mkdir(parents=True, exist_ok=True)
    tmp = root / f".tmp-{step}-{os.getpid()}"
    if tmp.exists():
        shutil.rmtree(tmp)
    tmp.mkdir()
    try:
        return _write_checkpoint(tmp, root, step, agent, env_id, datasets, extra, replay, env or {})
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)  # a full disk or a kill leaves no temporary folder behind
        raise


def _write_checkpoint(
    tmp: Path,
    root: Path,
    step: int,
    agent: DCWMAgent,
    env_id: str,
    datasets: list[dict[str, Any]],
    extra: dict[str, Any] | None,
    replay: dict[str, np.ndarray] | None,
    env: dict[str, Any],
) -> Path:
    state_dict = {k: v.detach().cpu().contiguous() for k, v in agent.model.state_dict().items()}
    save_file(state_dict, str(tmp / "model.safetensors"))
    tensors: dict[str, torch.Tensor] = {"rng/generator": agent.generator.get_state()}
    optim_meta = {}
    for name, optim in agent.optimizers().items():
        t, meta = _optim_to_flat(name, optim)
        tensors.update(t)
        optim_meta[name] = meta
    save_file(tensors, str(tmp / "optim.safetensors"))
    tasks = {"tasks": agent.tasks.to_dict()} if agent.tasks is not None else {}
    version = FORMAT_VERSION if tasks else SINGLE_TASK_FORMAT
    state = {
        "format_version": version,
        "step": step,
        "updates": agent.updates,
        "env_id": env_id,
        "obs_dim": agent.obs_dim,
        "act_dim": agent.act_dim,
        "datasets": datasets,
        "optimizers": optim_meta,
        "extra": extra or {},
        **({"env": env} if env else {}),
        **tasks,
    }
    (tmp / "state.json").write_text(json.dumps(state, indent=1))
    (tmp / "config.yaml").write_text(
        yaml.safe_dump(
            {
                "env_id": env_id,
                "obs_dim": agent.obs_dim,
                "act_dim": agent.act_dim,
                "agent": to_dict(agent.effective_config()),
                **({"env": env} if env else {}),
                **tasks,
            },
            sort_keys=False,
        )
    )
    if replay:
        save_numpy({k: np.ascontiguousarray(v) for k, v in replay.items()}, str(tmp / "replay.safetensors"))
    for f in tmp.iterdir():  # make the files durable before they become visible
        with open(f, "rb") as fh:
            os.fsync(fh.fileno())
    final = root / str(step)
    if final.exists():
        shutil.rmtree(final)
    os.replace(tmp, final)
    link = root / f".last-{os.getpid()}"
    if link.is_symlink() or link.exists():
        link.unlink()
    link.symlink_to(str(step))
    os.replace(link, root / "last")
    return final


def resolve_checkpoint(path: str | Path) -> Path:
    """A run folder (its checkpoints/last), a checkpoint folder or an `hf://USER/NAME[@REV]` agent (downloaded into
    the cache on first use: agent.hub) → the checkpoint folder."""
    if is_hub_path(path):
        path = resolve_agent(path, check=read_checkpoint_info)  # every field checked before the copy is cached
    path = Path(path)
    if not path.exists():
        raise DcwmError(f"checkpoint not found: {path}")
    for candidate in (path, path / "checkpoints" / "last", path / "last"):
        if (candidate / "model.safetensors").exists() and (candidate / "state.json").exists():
            for name in ("model.safetensors", "state.json", "config.yaml", "optim.safetensors", "replay.safetensors"):
                if (candidate / name).exists() or name != "replay.safetensors":
                    schema.regular_file(candidate / name, "a checkpoint file")  # a FIFO would block the load
            return candidate.resolve()
    raise DcwmError(f"{path} is neither a run folder with checkpoints/last nor a checkpoint folder")


def _checked_state(state: Any, where: str) -> dict[str, Any]:
    """state.json of a checkpoint: its format, counters, sizes and the optimisers' structure, each of its type."""
    state = schema.mapping(state, f"{where}: state.json")
    version = state.get("format_version", 1)
    if isinstance(version, bool) or not isinstance(version, int) or version < 1:
        raise DcwmError(
            f"{where}: state.json format_version must be a positive integer, got {schema.describe(version)}"
        )
    if version > FORMAT_VERSION:
        raise DcwmError(
            f"{where} was written by a newer dcwm (checkpoint format {version}; this one reads formats up to "
            f"{FORMAT_VERSION}): upgrade dcwm to load it"
        )
    for key in ("step", "env_id", "obs_dim", "act_dim"):
        if key not in state:
            raise DcwmError(f"{where}: state.json lacks {key}")
    schema.integer(state["step"], f"{where}: state.json step", 0)
    if "updates" in state:
        schema.integer(state["updates"], f"{where}: state.json updates", 0)
    schema.text(state["env_id"], f"{where}: state.json env_id")
    schema.integer(state["obs_dim"], f"{where}: state.json obs_dim", 1, schema.LIMITS["obs_dim"])
    schema.integer(state["act_dim"], f"{where}: state.json act_dim", 1, schema.LIMITS["act_dim"])
    datasets = state.get("datasets", [])
    if not isinstance(datasets, list) or not all(isinstance(d, dict) for d in datasets):
        raise DcwmError(f"{where}: state.json datasets must be a list of objects")
    extra = schema.mapping(state.get("extra", {}), f"{where}: state.json extra")
    # its keys and values: checked when an EnvConfig is built
    env = schema.mapping(state.get("env", {}), f"{where}: state.json env")
    if not all(isinstance(v, bool | int | str) or isinstance(v, float) and math.isfinite(v) for v in env.values()):
        raise DcwmError(f"{where}: state.json env holds a value that is not a plain number, flag or name")
    for key in ("env_steps", "episode", "next_eval", "next_checkpoint"):
        if key in extra:
            schema.integer(extra[key], f"{where}: state.json extra.{key}", 0)
    if "numpy_rng" in extra:
        _numpy_rng(extra["numpy_rng"], where)
    if "tasks" in state:
        if version < 3:
            raise DcwmError(
                f"{where}: state.json has a task vocabulary but format_version {version} (a vocabulary is format 3)"
            )
        state["tasks"] = TaskVocabulary.from_dict(
            state["tasks"], f"{where}: state.json", state["obs_dim"], state["act_dim"]
        )
    optimizers = state.get("optimizers")
    if optimizers is not None:
        schema.mapping(optimizers, f"{where}: state.json optimizers")
        for name, meta in optimizers.items():
            meta = schema.mapping(meta, f"{where}: state.json optimizers.{name}")
            groups = meta.get("param_groups")
            if not isinstance(groups, list) or not all(
                isinstance(g, dict) and isinstance(g.get("params"), list) for g in groups
            ):
                raise DcwmError(
                    f"{where}: state.json optimizers.{name}.param_groups must be a list of parameter groups"
                )
            entries = schema.mapping(meta.get("state", {}), f"{where}: state.json optimizers.{name}.state")
            for idx, values in entries.items():
                if (
                    not str(idx).isdigit()
                    or not isinstance(values, dict)
                    or not all(
                        v == "tensor" or (isinstance(v, int | float) and not isinstance(v, bool))
                        for v in values.values()
                    )
                ):
                    raise DcwmError(
                        f"{where}: state.json optimizers.{name}.state has a bad entry {schema.describe(idx)}: values "
                        "are tensors or numbers"
                    )
    return state


def _numpy_rng(value: Any, where: str) -> dict[str, Any]:
    """A numpy bit generator's state as `bit_generator.state` gives it (PCG64)."""
    value = schema.mapping(value, f"{where}: state.json extra.numpy_rng")
    inner = value.get("state")
    if (
        value.get("bit_generator") != "PCG64"
        or not isinstance(inner, dict)
        or not all(isinstance(inner.get(k), int) and not isinstance(inner.get(k), bool) for k in ("state", "inc"))
    ):
        raise DcwmError(f"{where}: state.json extra.numpy_rng is not a PCG64 generator state")
    for key in ("has_uint32", "uinteger"):
        schema.integer(value.get(key), f"{where}: state.json extra.numpy_rng.{key}", 0)
    return value


def read_checkpoint_info(path: str | Path) -> CheckpointInfo:
    """What a checkpoint says about itself, every field checked (`_checked_state`, AgentConfig's
    ranges) before anything is built from it."""
    ckpt = resolve_checkpoint(path)
    try:
        state = json.loads(schema.read_text(ckpt / "state.json", "state.json"))
    except ValueError as exc:
        raise DcwmError(f"{ckpt} is a corrupt checkpoint: state.json is not valid JSON ({short(exc)})") from None
    state = _checked_state(state, str(ckpt))
    try:
        config = yaml.safe_load(schema.read_text(ckpt / "config.yaml", "config.yaml"))  # safe_load: no tag runs code
    except yaml.YAMLError as exc:
        raise DcwmError(f"{ckpt} is a corrupt checkpoint: config.yaml is not valid YAML ({yaml_error(exc)})") from None
    if not isinstance(config, dict) or not isinstance(config.get("agent"), dict):
        raise DcwmError(f"{ckpt} is a corrupt checkpoint: config.yaml holds no agent mapping")
    try:
        agent_cfg = agent_config(config["agent"])  # format 1's flat planner keys or format 2's nested ones
    except DcwmError as exc:
        raise DcwmError(f"{ckpt}: config.yaml: {exc}") from None
    try:
        build(EnvConfig, state.get("env", {}))  # the protocol it was fine-tuned in: known keys, values in range
    except DcwmError as exc:
        raise DcwmError(f"{ckpt}: state.json env: {exc}") from None
    return CheckpointInfo(
        ckpt,
        state["step"],
        state["env_id"],
        state["obs_dim"],
        state["act_dim"],
        agent_cfg,
        state.get("datasets", []),
        state.get("extra", {}),
        state.get("env", {}),
        state.get("tasks"),
    )


def check_sizes(what: str, obs_dim: int, act_dim: int, spec: Any) -> None:
    """An agent (or a checkpoint of one) of these sizes acts in `spec`'s environment only if they are the env's."""
    if (obs_dim, act_dim) != (spec.obs_dim, spec.act_dim):
        raise DcwmError(
            f"{what} has sizes (obs {obs_dim}, action {act_dim}) that do not fit {spec.env_id} (obs {spec.obs_dim}, "
            f"action {spec.act_dim})"
        )


def _tasks_of(tasks: TaskVocabulary | None) -> str:
    return "one task" if tasks is None else f"{len(tasks)} tasks (embedding {tasks.embedding_dim})"


def _finite(tensors: dict[str, torch.Tensor], where: str) -> dict[str, torch.Tensor]:
    """Refuse NaN or infinite weights: a model loaded with them plans and learns on NaN without a word."""
    for name, t in tensors.items():
        if t.is_floating_point() and not bool(torch.isfinite(t).all()):
            raise DcwmError(f"{where}: {name} holds NaN or infinite values; the checkpoint is damaged")
    return tensors


def load_state(agent: DCWMAgent, info: CheckpointInfo, with_training_state: bool = True) -> None:
    """Load the checkpoint `info` describes into `agent` (built with its sizes, config and tasks): its weights, and
    its optimisers, generator and update count when `with_training_state`."""
    where = str(info.path)
    if with_training_state and "numpy_rng" not in info.extra:
        raise DcwmError(
            f"{where}: state.json lacks the training state (extra.numpy_rng) that resuming and fine-tuning need"
        )
    if agent.tasks != info.tasks:
        raise DcwmError(f"{where} holds an agent of {_tasks_of(info.tasks)}, this one is of {_tasks_of(agent.tasks)}")
    try:
        weights = _finite(
            load_file(str(info.path / "model.safetensors"), device=str(agent.device)), f"{where}/model.safetensors"
        )
        agent.model.load_state_dict(agent.model.with_prior_average(weights))
        if with_training_state:
            state = json.loads(schema.read_text(info.path / "state.json", "state.json"))
            tensors = _finite(load_file(str(info.path / "optim.safetensors")), f"{where}/optim.safetensors")
            for name, optim in agent.optimizers().items():
                _optim_from_flat(name, optim, tensors, state["optimizers"][name])
            agent.generator.set_state(tensors["rng/generator"])
            agent.updates = int(state["updates"])
    except DcwmError as exc:
        if where in str(exc):
            raise
        raise DcwmError(f"{where}: cannot load checkpoint ({exc})") from None
    except (SafetensorError, RuntimeError, KeyError, OSError, ValueError, TypeError, IndexError, AttributeError) as exc:
        raise DcwmError(f"{info.path}: cannot load checkpoint ({type(exc).__name__}: {short(exc)})") from None
