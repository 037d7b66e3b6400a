"""A sweep's grid: which tasks, seeds and stages, and each stage's options, checked before anything runs.

A sweep file is YAML with the keys of `SweepSpec`; stage options are the keyword arguments of the stage's own
config (`CollectConfig`, `pretrain_config`, `finetune_config`, `EvaluateConfig`), so every default stays where
it is written. The keys a sweep sets itself per job (task, seed, out, upstream checkpoint or datasets, resume)
are refused in a stage's options.

Arms compare ways to go from the same data to an evaluated agent, on the same collect and pretrain jobs and the
same seeds ("does planning help on my data?"): each arm has its own finetune and evaluate jobs, in the stage's
folder for the arm named `default` and in `<stage>-<arm>/` for the others.

`pretrain: {multitask: true}` pretrains one agent per seed over every task's datasets (in
`<out>/<suite>/multitask/<seed>/pretrain/`, after all of that seed's collect jobs); each task's finetune and
evaluate jobs then start from it, for their own task.

`checkpoint: RUN | CHECKPOINT | hf://USER/NAME[@REV]` starts the sweep from an agent it did not train (one pulled or
given), in place of a pretrain stage: every arm's finetune job (a from-scratch arm's aside) fine-tunes it, an
evaluate job with no finetune before it evaluates it. It is read (an `hf://` agent downloaded into dcwm's cache)
and checked once, before any job starts; the jobs then read the cached copy.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from dcwm_pipeline.config import read_yaml
from dcwm_pipeline.envs.task_sets import resolve_tasks as _resolve_tasks
from dcwm_pipeline.errors import DcwmError
from dcwm_pipeline.peers import check_installed, peer

STAGES = ("collect", "pretrain", "finetune", "evaluate")
# What the sweep sets per job; a stage's options may not.
MANAGED = {
    "collect": {"task", "seed", "out", "overwrite"},
    "pretrain": {"datasets", "out", "seed", "resume", "overwrite"},
    "finetune": {"task", "checkpoint", "from_scratch", "out", "seed", "resume", "overwrite"},
    "evaluate": {"task", "checkpoint", "policy", "out", "overwrite"},
}
COLLECT_KEYS = {"sources", "seed_stride"}  # the collect stage's own keys; the rest are shared by its sources
DEFAULT_ARM = "default"  # the arm a sweep without `arms` runs: the stages' own folders
# Built-in arms (a sweep file's `arms:` names them, or defines its own with the same keys):
ARMS: dict[str, dict[str, Any]] = {
    DEFAULT_ARM: {},  # fine-tune the pretrained agent with the defaults (MPPI in the trust region), evaluate it
    # evaluate the pretrained agent: MPPI offline; its prior-policy row is behaviour cloning
    "offline": {"finetune": False},
    # behaviour cloning alone: no plans, cheap
    "bc": {
        "finetune": False,
        "evaluate": {"mode": "policy", "baselines": False},
    },
    # no planning at all
    "prior-only": {
        "finetune": {"act": "policy"},
        "evaluate": {"mode": "policy", "baselines": False},
    },
    # the default arm's fine-tuned agent acting with its prior policy: the same weights with and without plans
    "default-policy": {"agent_of": DEFAULT_ARM, "evaluate": {"mode": "policy", "baselines": False}},
    # no offline data
    "scratch": {
        "from_scratch": True,
        "finetune": {"recipe": "paper"},
        "evaluate": {"baselines": False},
    },
    # Planning that leaves the prior where the critics agree: FOWM's uncertainty penalty (its manipulation cost, 1)
    # with a 4x wider trust region than the default's, fine-tuned and evaluated that way
    "uncertainty": {
        "finetune": {"overrides": {"uncertainty_cost": 1.0, "mppi_trust_radius": 0.2}},
        "evaluate": {"baselines": False},
    },
    # Model-free peers (dcwm_pipeline.peers) from the collect stage's files, no pretrain; at dcwm's update-to-data
    # ratio (the finetune stage's updates_per_step) and at the published one
    "rlpd": {"peer": "rlpd", "evaluate": {"baselines": False}},
    "rlpd-utd20": {"peer": "rlpd", "finetune": {"updates_per_step": 20}, "evaluate": {"baselines": False}},
    # pretrained offline on those files, then fine-tuned online (published update ratio 1 = dcwm's default)
    "iql": {"peer": "iql", "evaluate": {"baselines": False}},
    "calql": {"peer": "calql", "evaluate": {"baselines": False}},
}
# dcwm beside what a user would pick instead, on the same data and seeds
ARM_SETS = {
    # what each part adds, on the same data and seeds
    "ablation": (
        DEFAULT_ARM,
        "offline",
        "prior-only",
        "default-policy",
        "scratch",
    ),
    "peers": (DEFAULT_ARM, "bc", "rlpd", "iql", "calql"),
}
MULTITASK = "multitask"  # the task name of a multi-task pretrain job: <suite>/multitask
SWEEP_PRETRAIN_KEYS = {"multitask"}  # the pretrain stage's own key; its other keys are pretrain_config's
ARM_STAGES = ("finetune", "evaluate")  # the stages each arm runs for itself; collect and pretrain are shared


def resolve_tasks(items: list[str] | tuple[str, ...]) -> tuple[str, ...]:
    """Task ids and set names → canonical task ids, in order, each once; an unknown one is a one-line error."""
    return _resolve_tasks(items, "--tasks (e.g. mw/reach-v3,mw/push-v3 or mt10) or `tasks:` in the sweep file")


DATASET_KEY = "dataset"  # a collect source that is the user's own dataset, not a rollout


@dataclass(frozen=True)
class CollectStage:
    """The collect stage: one dataset per source (a CollectConfig's options); source seeds never overlap across sweep
    seeds.

    A source `{dataset: PATH}` is a dataset the user already has (any format dcwm reads, or hf://USER/NAME[@REV]),
    its path with `{task}` (e.g. push-v3) and `{seed}` (the sweep seed) filled in per job: the sweep then compares its
    arms on the user's own logs. Its collect job checks the file (the job's task, readable) and hands it on as it is."""

    sources: tuple[dict[str, Any], ...] = ({},)  # each: CollectConfig keys plus seed_offset, or {dataset: PATH}
    seed_stride: int = 100_000  # sweep seed s collects episodes from seed s·stride + seed_offset on

    def source_configs(self, task: str, seed: int) -> list[dict[str, Any]]:
        """Each source's CollectConfig keyword arguments for one (task, seed), the sweep's own keys included; a
        dataset source: its path for that (task, seed)."""
        out = []
        for src in self.sources:
            if DATASET_KEY in src:
                out.append({DATASET_KEY: dataset_path(src[DATASET_KEY], task, seed)})
                continue
            src = dict(src)
            offset = src.pop("seed_offset", 0)
            out.append({**src, "task": task, "seed": seed * self.seed_stride + int(offset)})
        return out


def dataset_path(template: str, task: str, seed: int) -> str:
    """A dataset source's path for one job: `{task}` (the task without its suite, e.g. push-v3) and `{seed}` filled
    in."""
    try:
        return template.format(task=task.partition("/")[2], seed=seed)
    except (KeyError, IndexError, ValueError) as exc:
        raise DcwmError(
            f"collect dataset {template!r}: use {{task}} and {{seed}} only ({type(exc).__name__}: {exc})"
        ) from None


@dataclass(frozen=True)
class Arm:
    """One way from the sweep's data to an evaluated agent: fine-tune the pretrained agent (or not, or from scratch)
    with these finetune options over the sweep's, then evaluate with these evaluate options over the sweep's."""

    name: str = DEFAULT_ARM
    finetune: bool = True  # False: the pretrained agent is evaluated as it is
    from_scratch: bool = False  # True: no pretrained start and no offline data, the same online budget
    finetune_options: dict[str, Any] = field(default_factory=dict)
    evaluate_options: dict[str, Any] = field(default_factory=dict)
    agent_of: str | None = None  # another arm whose fine-tuned agent this arm evaluates (no fine-tune of its own)
    # A model-free peer (dcwm_pipeline.peers.PEERS) trained by this arm's finetune job from the collect stage's files
    # (no pretrain), its `overrides` the peer's settings over configs/peers/<peer>.yaml; evaluated as dcwm's agents are.
    peer: str | None = None

    def to_dict(self) -> dict[str, Any]:
        d = {
            "finetune": dict(self.finetune_options) if self.finetune else False,
            "from_scratch": self.from_scratch,
            "evaluate": dict(self.evaluate_options),
        }
        d = {**d, "agent_of": self.agent_of} if self.agent_of is not None else d
        return {**d, "peer": self.peer} if self.peer is not None else d


def parse_arms(value: Any) -> tuple[Arm, ...]:
    """A sweep file's `arms`: an arm set's name (ablation), a list of built-in arm names, or a mapping name → settings
    (`finetune`: false or options, `from_scratch`, `evaluate`: options, `agent_of`: the arm whose fine-tuned agent it
    evaluates instead of fine-tuning one; none: the built-in arm of that name)."""
    if value is None:
        return (Arm(),)
    if isinstance(value, str) and value.strip() in ARM_SETS:
        value = list(ARM_SETS[value.strip()])
    if isinstance(value, str | list | tuple):
        names = [str(v).strip() for v in _as_list(value, "arms")]
        unknown = [n for n in names if n not in ARMS]
        if unknown:
            raise DcwmError(
                f"unknown arm {unknown[0]!r}: give an arm set ({', '.join(ARM_SETS)}), built-in arms "
                f"({', '.join(ARMS)}), or a mapping of arm names to their settings"
            )
        value = {n: None for n in names}
    if not isinstance(value, dict) or not value:
        raise DcwmError(
            f"arms must be an arm set ({', '.join(ARM_SETS)}), a list of arm names or a mapping, got {value!r}"
        )
    arms = []
    for name, settings in value.items():
        name = str(name)
        if not name.replace("-", "").replace("_", "").isalnum() or not name[0].isalnum():
            raise DcwmError(f"arm name {name!r}: letters, digits, - and _ only (it names the arm's job folders)")
        if settings is None:
            if name not in ARMS:
                raise DcwmError(f"arm {name!r} is not built in ({', '.join(ARMS)}): give its settings")
            settings = ARMS[name]
        settings = _mapping(settings, f"arms.{name}")
        bad = sorted(set(settings) - {"finetune", "from_scratch", "evaluate", "agent_of", "peer"})
        if bad:
            raise DcwmError(
                f"arms.{name}: unknown key(s) {', '.join(bad)}; known: agent_of, evaluate, finetune, from_scratch, peer"
            )
        of_peer = settings.get("peer")
        if of_peer is not None:
            peer(str(of_peer))  # an unknown peer: one line listing the known ones
            if (
                settings.get("finetune") is False
                or settings.get("from_scratch")
                or settings.get("agent_of") is not None
            ):
                raise DcwmError(
                    f"arms.{name}: a peer arm trains its peer in its finetune job (no finetune: false, from_scratch "
                    "or agent_of)"
                )
        of = settings.get("agent_of")
        ft = settings.get("finetune", False if of is not None else {})
        scratch = settings.get("from_scratch", False)
        if not isinstance(scratch, bool) or not (ft is False or ft is None or isinstance(ft, dict)):
            raise DcwmError(
                f"arms.{name}: finetune must be false or a mapping of finetune options, from_scratch true or false"
            )
        if scratch and ft is False:
            raise DcwmError(
                f"arms.{name}: from_scratch needs a finetune (finetune: false evaluates the pretrained agent)"
            )
        if of is not None and (not isinstance(of, str) or of == name or ft is not False or scratch):
            raise DcwmError(
                f"arms.{name}: agent_of names another arm, whose fine-tuned agent it evaluates (with no finetune or "
                "from_scratch of its own)"
            )
        arms.append(
            Arm(
                name,
                ft is not False,
                scratch,
                dict(ft or {}),
                _mapping(settings.get("evaluate"), f"arms.{name}.evaluate"),
                of,
                None if of_peer is None else str(of_peer),
            )
        )
    return tuple(arms)


@dataclass(frozen=True)
class SweepSpec:
    """Tasks × seeds × stages, and the options of each stage (the keyword arguments of its config)."""

    tasks: tuple[str, ...]
    seeds: tuple[int, ...] = (0,)
    stages: tuple[str, ...] = STAGES
    recipe: str | None = None  # pretrain's recipe (and a from-scratch finetune's); None: theirs
    preset: str | None = None  # pretrain's size preset (and a from-scratch finetune's); None: theirs
    retries: int = 2  # a failed or killed job runs again this many times, then it is reported
    collect: CollectStage = field(default_factory=CollectStage)
    pretrain: dict[str, Any] = field(default_factory=dict)
    finetune: dict[str, Any] = field(default_factory=dict)
    evaluate: dict[str, Any] = field(default_factory=dict)
    arms: tuple[Arm, ...] = (Arm(),)  # the ways from pretrain to evaluate compared on the same data and seeds
    # The agent the finetune and evaluate jobs start from instead of a pretrain stage: a run or checkpoint folder (kept
    # as an absolute path) or hf://USER/NAME[@REV]; None: the sweep's own pretrain (or from scratch without one).
    checkpoint: str | None = None

    def to_dict(self) -> dict[str, Any]:
        d = dataclasses.asdict(self)
        d["tasks"], d["seeds"], d["stages"] = list(self.tasks), list(self.seeds), list(self.stages)
        d["collect"] = {"seed_stride": self.collect.seed_stride, "sources": [dict(s) for s in self.collect.sources]}
        d["arms"] = {a.name: a.to_dict() for a in self.arms}
        return d

    def arm(self, name: str) -> Arm:
        return next(a for a in self.arms if a.name == name)

    def job_arm(self, job: Job) -> Arm:
        """The arm a finetune or evaluate job belongs to; collect and pretrain are every arm's (the plain default)."""
        return self.arm(job.arm) if job.stage in ARM_STAGES else Arm()

    @property
    def multitask(self) -> bool:
        """One pretrain per seed over every task's datasets (`pretrain: {multitask: true}`)."""
        return bool(self.pretrain.get("multitask", False))


def merge_dotted(values: dict[str, Any], overrides: dict[str, Any]) -> dict[str, Any]:
    """Apply `stage.key=value` overrides (from --set) onto a sweep file's mapping, nested by dots."""
    out = {k: (dict(v) if isinstance(v, dict) else v) for k, v in values.items()}
    for dotted, value in overrides.items():
        *path, last = dotted.split(".")
        node = out
        for part in path:
            if not isinstance(node.get(part, {}), dict):
                raise DcwmError(f"--set {dotted}: {part!r} is not a section")
            node[part] = dict(node.get(part) or {})
            node = node[part]
        node[last] = value
    return out


def _as_list(value: Any, key: str) -> list[Any]:
    if value is None:
        return []
    if isinstance(value, str):
        return [v.strip() for v in value.split(",") if v.strip()]
    if isinstance(value, list | tuple):
        return list(value)
    raise DcwmError(f"sweep key {key!r} must be a list or a comma-separated string, got {value!r}")


def _mapping(value: Any, key: str) -> dict[str, Any]:
    if value is None:
        return {}
    if not isinstance(value, dict):
        raise DcwmError(f"sweep key {key!r} must be a mapping of options, got {value!r}")
    return dict(value)


def _dataset_source(src: dict[str, Any]) -> dict[str, Any]:
    """A collect source as given; a dataset source alone (nothing to roll out) with its path made absolute, as the
    jobs may run in other folders."""
    if DATASET_KEY not in src:
        return src
    path, others = src[DATASET_KEY], sorted(set(src) - {DATASET_KEY})
    if not isinstance(path, str) or not path.strip():
        raise DcwmError(f"collect dataset must be a path (with {{task}} and {{seed}} where they differ), got {path!r}")
    if others:
        raise DcwmError(f"a collect source with a dataset rolls nothing out: {', '.join(others)} do not apply to it")
    from dcwm_pipeline.data.hub import is_hub_path

    return {DATASET_KEY: path if is_hub_path(path) else str(Path(path).expanduser().absolute())}


def build_spec(values: dict[str, Any], out: Path | None = None) -> SweepSpec:
    """A checked SweepSpec from a mapping (a sweep file with the command line's values on top).

    `out`, when given, is the sweep folder: a stage already done there counts as an upstream stage."""
    known = {f.name for f in dataclasses.fields(SweepSpec)}
    unknown = sorted(set(values) - known)
    if unknown:
        raise DcwmError(f"unknown sweep key(s) {', '.join(unknown)}; known: {', '.join(sorted(known))}")
    tasks = resolve_tasks(_as_list(values.get("tasks"), "tasks"))
    try:
        seeds = tuple(int(s) for s in _as_list(values.get("seeds", [0]), "seeds"))
    except (TypeError, ValueError):
        raise DcwmError(f"seeds must be integers, got {values.get('seeds')!r}") from None
    if not seeds or any(s < 0 for s in seeds) or len(set(seeds)) != len(seeds):
        raise DcwmError(f"seeds must be distinct integers ≥ 0, got {list(seeds)}")
    stages = tuple(str(s) for s in _as_list(values.get("stages", list(STAGES)), "stages"))
    bad = [s for s in stages if s not in STAGES]
    if bad or not stages or len(set(stages)) != len(stages):
        raise DcwmError(f"stages must be distinct names from {', '.join(STAGES)}, got {', '.join(stages) or 'none'}")
    stages = tuple(s for s in STAGES if s in stages)  # the chain's order, whatever order they were given in
    retries = values.get("retries", SweepSpec.retries)
    if not isinstance(retries, int) or isinstance(retries, bool) or retries < 0:
        raise DcwmError(f"retries must be an integer ≥ 0, got {retries!r}")

    collect = _mapping(values.get("collect"), "collect")
    shared = {k: v for k, v in collect.items() if k not in COLLECT_KEYS}
    raw_sources = collect.get("sources", [{}])
    if not isinstance(raw_sources, list) or not raw_sources:
        raise DcwmError("collect.sources must be a non-empty list of collect options (one dataset each)")
    sources = tuple(
        _dataset_source(src) for src in ({**shared, **_mapping(s, "collect.sources[]")} for s in raw_sources)
    )
    stride = collect.get("seed_stride", CollectStage.seed_stride)
    if not isinstance(stride, int) or stride < 1:
        raise DcwmError(f"collect.seed_stride must be an integer ≥ 1, got {stride!r}")

    pretrain = _mapping(values.get("pretrain"), "pretrain")
    if not isinstance(pretrain.get("multitask", False), bool):
        raise DcwmError(f"pretrain.multitask must be true or false, got {pretrain['multitask']!r}")
    if pretrain.get("multitask") and len({t.partition("/")[0] for t in tasks}) > 1:
        raise DcwmError(
            "pretrain.multitask trains one agent on tasks of one suite (one observation and action size); these are "
            f"of {', '.join(sorted({t.partition('/')[0] for t in tasks}))}"
        )
    checkpoint = _parse_checkpoint(values.get("checkpoint"), stages)
    spec = SweepSpec(
        tasks=tasks,
        seeds=seeds,
        stages=stages,
        recipe=values.get("recipe"),
        preset=values.get("preset"),
        retries=retries,
        collect=CollectStage(sources, stride),
        **{s: _mapping(values.get(s), s) for s in ("pretrain", "finetune", "evaluate")},
        arms=parse_arms(values.get("arms")),
        checkpoint=checkpoint,
    )
    check_options(spec, out)
    return spec


def _parse_checkpoint(value: Any, stages: tuple[str, ...]) -> str | None:
    """The sweep's `checkpoint` as its jobs are given it: hf://… as written, a local folder as an absolute path (a
    Ray worker need not run in this folder). A sweep starts from its pretrain stage or from this, not both."""
    from dcwm_pipeline.data.hub import is_hub_path

    if value is None:
        return None
    if not isinstance(value, str) or not value.strip():
        raise DcwmError(
            f"checkpoint must be a run folder, a checkpoint folder or hf://USER/NAME[@REVISION], got {value!r}"
        )
    if "pretrain" in stages:
        raise DcwmError(
            "a sweep starts from its pretrain stage or from `checkpoint` (--checkpoint), not both: drop pretrain from "
            "the stages (e.g. --stages finetune,evaluate), or the checkpoint"
        )
    value = value.strip()
    return value if is_hub_path(value) else str(Path(value).expanduser().resolve())


def load_spec(path: Path | None, overrides: dict[str, Any], out: Path | None = None) -> SweepSpec:
    """The sweep file (if any) with the command line's values (and --set stage.key=value) on top."""
    values = read_yaml(path) if path is not None else {}
    if "arms" in overrides:
        overrides = {**overrides, "arms": choose_arms(values.get("arms"), overrides["arms"])}
    return build_spec(merge_dotted(values, overrides), out)


def choose_arms(defined: Any, chosen: Any) -> Any:
    """--arms over a sweep file's `arms:`: names the file defines keep the file's settings, others are built-in (or an
    arm set), so a flag can pick some of a file's own arms."""
    if (
        not isinstance(defined, dict)
        or isinstance(chosen, dict)
        or (isinstance(chosen, str) and chosen.strip() in ARM_SETS)
    ):
        return chosen
    names = [str(n).strip() for n in _as_list(chosen, "arms")]
    unknown = [n for n in names if n not in defined and n not in ARMS]
    if unknown:
        raise DcwmError(
            f"unknown arm {unknown[0]!r}: the sweep file defines {', '.join(map(str, defined))}; built in: "
            f"{', '.join(ARMS)}; arm sets: {', '.join(ARM_SETS)}"
        )
    return {n: defined.get(n) for n in names}


def _refuse(stage: str, options: dict[str, Any], cls: type) -> None:
    names = {f.name for f in dataclasses.fields(cls)} - MANAGED[stage]
    managed = sorted(set(options) & MANAGED[stage])
    if managed:
        hint = (
            " (the agent a sweep starts from is its own `checkpoint:`, --checkpoint on the command line)"
            if "checkpoint" in managed
            else ""
        )
        raise DcwmError(f"{stage} option(s) {', '.join(managed)} are set by the sweep for each job; remove them{hint}")
    unknown = sorted(set(options) - names)
    if unknown:
        raise DcwmError(f"unknown {stage} option(s) {', '.join(unknown)}; known: {', '.join(sorted(names))}")


def check_options(spec: SweepSpec, out: Path | None = None) -> None:
    """Every stage's options build its config (names, types, recipe and preset names, agent keys) before any job
    starts."""
    from dcwm_pipeline.agent.config import load_agent_config
    from dcwm_pipeline.collect import CollectConfig
    from dcwm_pipeline.config import build
    from dcwm_pipeline.data.files import check_file_name
    from dcwm_pipeline.training.offline import PretrainConfig, pretrain_config

    task = spec.tasks[0]
    stems = set()
    if "collect" in spec.stages:
        check_dataset_sources(spec)
    for src in spec.collect.sources:
        if DATASET_KEY in src:
            continue
        opts = {k: v for k, v in src.items() if k != "seed_offset"}
        _refuse("collect", opts, CollectConfig)
        if not isinstance(src.get("seed_offset", 0), int):
            raise DcwmError(f"collect seed_offset must be an integer, got {src['seed_offset']!r}")
        cfg = build(CollectConfig, {**opts, "task": task})
        if cfg.name is not None:
            check_file_name(cfg.name, "collect name")
        stem = cfg.stem(task.split("/", 1)[1])
        if stem in stems:
            raise DcwmError(f"two collect sources write the same dataset name {stem!r}; give one of them a `name`")
        stems.add(stem)
    _refuse("pretrain", {k: v for k, v in spec.pretrain.items() if k not in SWEEP_PRETRAIN_KEYS}, PretrainConfig)
    pre = pretrain_config(**pretrain_options(spec), datasets=("x.hdf5",))
    load_agent_config(pre.preset, pre.overrides, recipe=pre.recipe)
    for arm in spec.arms:
        try:
            _check_arm(spec, arm, task, pre.preset)
        except DcwmError as exc:
            raise DcwmError(f"arm {arm.name}: {exc}" if len(spec.arms) > 1 else str(exc)) from None
    for src in spec.collect.sources:
        if DATASET_KEY not in src:
            _check_env_and_planner("collect", src, task)
    if spec.checkpoint is not None:
        _check_start(spec)
    for job, up in plan(spec, out):
        of = spec.job_arm(job).agent_of
        if job.stage == "evaluate" and of is not None and up is None:
            raise DcwmError(
                f"arm {job.arm} evaluates arm {of}'s fine-tuned agent: run that arm too (--arms {of},{job.arm}), or "
                "have its finetune done in the sweep folder"
            )
        if job.stage == "finetune" and up is None and spec.job_arm(job).peer is not None:
            raise DcwmError(
                f"arm {job.arm} trains its peer from the collect stage's files: put collect in the stages (or have it "
                "done in the sweep folder)"
            )
        if job.stage in ("pretrain", "evaluate") and up is None and start_checkpoint(spec, job, up) is None:
            need = "collect" if job.stage == "pretrain" else "pretrain or finetune"
            raise DcwmError(f"stage {job.stage} needs {need} in the stages (or already done in the sweep folder)")
        if job.stage == "pretrain" and len(extra_upstreams(spec, job, out)) != len(spec.tasks) - 1 and spec.multitask:
            raise DcwmError(
                "a multi-task pretrain needs every task's collect in the stages (or already done in the sweep folder)"
            )


def _check_start(spec: SweepSpec) -> None:
    """The sweep's start agent, read and checked once before any job starts (an hf:// agent is downloaded into the
    cache here, so the jobs read it from there), and of the suite of every task it is to act in."""
    from dcwm_pipeline.agent.checkpoint import read_checkpoint_info

    info = read_checkpoint_info(spec.checkpoint)
    suite = info.env_id.partition("/")[0]
    other = [t for t in spec.tasks if t.partition("/")[0] != suite]
    if other:
        raise DcwmError(
            f"checkpoint {spec.checkpoint} is an agent for {info.env_id}: it cannot act in {other[0]} (another suite, "
            "other observation and action sizes)"
        )


def check_dataset_sources(spec: SweepSpec) -> None:
    """Every dataset source of every (task, seed) exists and is of its task, before any job starts (its metadata
    read, no episode)."""
    from dcwm_pipeline.data import open_dataset
    from dcwm_pipeline.data.hub import is_hub_path

    for task in spec.tasks:
        for seed in spec.seeds:
            for src in spec.collect.source_configs(task, seed):
                path = src.get(DATASET_KEY)
                if path is None or is_hub_path(path):  # an hf:// dataset is checked by its job, once downloaded
                    continue
                if not Path(path).exists():
                    raise DcwmError(f"collect dataset for {task} seed {seed}: {path} not found")
                with open_dataset(path) as reader:
                    env_id = reader.metadata.env_id
                if env_id != task:
                    raise DcwmError(f"collect dataset for {task} seed {seed}: {path} holds {env_id} episodes")


def start_checkpoint(spec: SweepSpec, job: Job, upstream: Job | None) -> str | None:
    """The sweep's `checkpoint` for a job that starts from it: a finetune (not from scratch; with or without its
    task's collect as few-shot data) or an evaluate with no job of the sweep before it; None for every other job."""
    if spec.checkpoint is None or job.stage not in ARM_STAGES or (upstream is not None and upstream.stage != "collect"):
        return None
    arm = spec.arm(job.arm)
    return None if arm.from_scratch or arm.peer is not None else spec.checkpoint


def _check_arm(spec: SweepSpec, arm: Arm, task: str, preset: str) -> None:
    """An arm's finetune and evaluate options (the sweep's with the arm's on top) build their configs."""
    from dcwm_pipeline.agent.config import load_agent_config
    from dcwm_pipeline.config import build
    from dcwm_pipeline.evaluation.evaluate import EvaluateConfig
    from dcwm_pipeline.training.online import FinetuneConfig, check_act

    if arm.peer is not None:  # its library installed, its settings built, before any job runs
        from dcwm_pipeline.peers.config import load_peer_config

        check_installed(arm.peer)
        opts = {**spec.finetune, **arm.finetune_options}
        _refuse("finetune", opts, FinetuneConfig)
        load_peer_config(arm.peer, build(FinetuneConfig, {**opts, "task": task}).overrides)
        _check_env_and_planner("finetune", opts, task)
    elif arm.finetune:
        opts = {**spec.finetune, **arm.finetune_options}
        _refuse("finetune", opts, FinetuneConfig)
        ft = build(FinetuneConfig, {**opts, "task": task})
        check_act(ft.act)
        load_agent_config(preset, ft.overrides)  # its agent keys exist and parse (a checkpoint brings the rest)
        _check_env_and_planner("finetune", opts, task)
    opts = {**spec.evaluate, **arm.evaluate_options}
    _refuse("evaluate", opts, EvaluateConfig)
    build(EvaluateConfig, {**opts, "task": task})
    _check_env_and_planner("evaluate", opts, task)


def _check_env_and_planner(stage: str, options: dict[str, Any], task: str) -> None:
    """A stage's `env` (what --env sets) builds the protocol and its `planner` (what --plan sets) holds planner keys."""
    from dcwm_pipeline.agent.planners import planner_keys
    from dcwm_pipeline.envs import load_env_config, parse_env_id

    for key in ("env", "planner"):
        if not isinstance(options.get(key, {}), dict):
            raise DcwmError(f"{stage} option {key} must be a mapping of settings, got {options[key]!r}")
    try:
        load_env_config(parse_env_id(task)[0], options.get("env"))
    except DcwmError as exc:
        raise DcwmError(f"{stage} env: {exc}") from None
    keys = planner_keys()
    bad = sorted(set(options.get("planner", {})) - set(keys))
    if bad:
        raise DcwmError(
            f"{stage} planner: {', '.join(bad)} "
            f"{'is not a planner setting' if len(bad) == 1 else 'are not planner settings'} (agent settings are a "
            f"pretrain or finetune stage's `overrides`); choose from {', '.join(keys)}"
        )


def pretrain_options(spec: SweepSpec) -> dict[str, Any]:
    """pretrain_config keyword arguments: the sweep's recipe and preset under the stage's own options."""
    top = {k: v for k, v in (("recipe", spec.recipe), ("preset", spec.preset)) if v is not None}
    return {**top, **{k: v for k, v in spec.pretrain.items() if k not in SWEEP_PRETRAIN_KEYS}}


def finetune_options(spec: SweepSpec, from_scratch: bool) -> dict[str, Any]:
    """finetune_config keyword arguments; the sweep's recipe and preset apply only from scratch (a checkpoint keeps its
    own)."""
    top = {k: v for k, v in (("recipe", spec.recipe), ("preset", spec.preset)) if v is not None} if from_scratch else {}
    return {**top, **spec.finetune}


@dataclass(frozen=True)
class Job:
    """One (task, seed, stage) of the grid, for one arm: its folder is <out>/<task>/<seed>/<stage>/ (the default arm's,
    and collect's and pretrain's, which every arm shares) or <out>/<task>/<seed>/<stage>-<arm>/."""

    task: str
    seed: int
    stage: str
    arm: str = DEFAULT_ARM

    @property
    def folder(self) -> str:
        return (
            self.stage
            if self.arm == DEFAULT_ARM or self.stage in ("collect", "pretrain")
            else f"{self.stage}-{self.arm}"
        )

    @property
    def key(self) -> str:
        return f"{self.task}/{self.seed}/{self.folder}"

    def dir(self, out: Path) -> Path:
        return Path(out) / self.task / str(self.seed) / self.folder


def is_done(job_dir: Path) -> bool:
    return (job_dir / "done").is_file()


def multitask_job(spec: SweepSpec, seed: int) -> Job:
    """A seed's one pretrain over every task's datasets (`pretrain: {multitask: true}`)."""
    return Job(f"{spec.tasks[0].partition('/')[0]}/{MULTITASK}", seed, "pretrain")


def _runs(spec: SweepSpec, job: Job, out: Path | None) -> bool:
    return job.stage in spec.stages or (out is not None and is_done(job.dir(out)))


def extra_upstreams(spec: SweepSpec, job: Job, out: Path | None) -> tuple[Job, ...]:
    """The jobs a job needs beside its upstream: a multi-task pretrain's other tasks' collects."""
    if not (spec.multitask and job.stage == "pretrain"):
        return ()
    return tuple(c for c in (Job(t, job.seed, "collect") for t in spec.tasks[1:]) if _runs(spec, c, out))


def upstream_job(spec: SweepSpec, job: Job, out: Path | None) -> Job | None:
    """The job a job starts from: the nearest earlier stage of its chain that this sweep runs or that is done in `out`.

    collect has none; pretrain needs collect; finetune starts from pretrain (without one, or in a from-scratch arm, it
    trains from scratch); evaluate takes the arm's fine-tuned agent, else (or in an arm without finetune) the pretrained
    one. With the sweep's `checkpoint`, no job is a pretrain's: where the pretrain would be, the job starts from the
    checkpoint (start_checkpoint); a finetune's upstream is then the task's collect, whose episodes it mixes into its
    batches (few-shot, `finetune --dataset`), or none. An arm with `agent_of` evaluates that arm's finetune (one this
    sweep runs, or one done in `out`)."""
    arm = spec.job_arm(job)
    if job.stage == "evaluate" and arm.agent_of is not None:
        up = Job(job.task, job.seed, "finetune", arm.agent_of)
        runs = "finetune" in spec.stages and any(a.name == arm.agent_of and a.finetune for a in spec.arms)
        return up if runs or (out is not None and is_done(up.dir(out))) else None
    if spec.multitask and job.stage == "pretrain":  # its first task's collect (the others: extra_upstreams)
        first = Job(spec.tasks[0], job.seed, "collect")
        return first if _runs(spec, first, out) else None
    start = ("collect",) if spec.checkpoint is not None or arm.peer is not None else ("pretrain",)  # a peer: the files
    chain = {
        "collect": (),
        "pretrain": ("collect",),
        "finetune": () if arm.from_scratch else start,
        "evaluate": ("finetune",) if arm.from_scratch else ("finetune", "pretrain") if arm.finetune else ("pretrain",),
    }
    for stage in chain[job.stage]:
        if stage == "pretrain" and (
            spec.checkpoint is not None or arm.peer is not None
        ):  # the sweep starts from its checkpoint instead
            continue
        up = (
            multitask_job(spec, job.seed)
            if stage == "pretrain" and spec.multitask
            else Job(job.task, job.seed, stage, job.arm)
        )
        if _runs(spec, up, out):
            return up
    return None


def _jobs(spec: SweepSpec, task: str, seed: int, out: Path | None) -> list[tuple[Job, Job | None]]:
    """One (task, seed)'s jobs with their upstream: collect and pretrain once (a multi-task sweep's pretrain is the
    seed's, not the task's), then each arm's finetune and evaluate (an arm that evaluates another's agent after the
    others)."""
    jobs = [
        Job(task, seed, s)
        for s in ("collect", "pretrain")
        if s in spec.stages and not (s == "pretrain" and spec.multitask)
    ]
    for arm in sorted(spec.arms, key=lambda a: a.agent_of is not None):  # upstream jobs first
        jobs += [
            Job(task, seed, s, arm.name) for s in ARM_STAGES if s in spec.stages and (s != "finetune" or arm.finetune)
        ]
    return [(job, upstream_job(spec, job, out)) for job in jobs]


def plan(spec: SweepSpec, out: Path | None) -> list[tuple[Job, Job | None]]:
    """Every job with the job it starts from (None: none), upstream jobs first."""
    if not spec.multitask:
        return [pair for seed in spec.seeds for task in spec.tasks for pair in _jobs(spec, task, seed, out)]
    pairs = []
    for seed in spec.seeds:  # every task's collect, the seed's one pretrain, then every task's finetune and evaluate
        per_task = [_jobs(spec, task, seed, out) for task in spec.tasks]
        pairs += [p for jobs in per_task for p in jobs if p[0].stage == "collect"]
        if "pretrain" in spec.stages:
            job = multitask_job(spec, seed)
            pairs.append((job, upstream_job(spec, job, out)))
        pairs += [p for jobs in per_task for p in jobs if p[0].stage != "collect"]
    return pairs


def job_options(spec: SweepSpec, job: Job, upstream: Job | None) -> dict[str, Any]:
    """What a job is run with, apart from its upstream's outputs: recorded in its `done`, compared on a re-run."""
    if job.stage == "collect":
        return {"sources": spec.collect.source_configs(job.task, job.seed)}
    if job.stage == "pretrain":
        return pretrain_options(spec)
    arm = spec.arm(job.arm)
    start = start_checkpoint(spec, job, upstream)
    given = {"checkpoint": start} if start is not None else {}  # in `done`: another start agent is another job
    if job.stage == "finetune" and arm.peer is not None:  # the sweep's finetune options (the budget), the peer's name
        return {**finetune_options(spec, from_scratch=False), **arm.finetune_options, "peer": arm.peer}
    if job.stage == "finetune":
        return {
            **finetune_options(spec, from_scratch=upstream is None and start is None),
            **arm.finetune_options,
            **given,
        }
    return {**spec.evaluate, **arm.evaluate_options, **given}
