"""One job of a sweep, run in the calling process: a Ray worker, or the driver when run one by one.

A job's outputs are the stage's usual run layout in <out>/<task>/<seed>/<stage>/, its stdout and stderr go to
log.txt there, and a `done` file (its record: options, seconds, a summary of the results) is written last and
atomically. A job without `done` is unfinished: run again, it resumes from the stage's last checkpoint
(pretrain, finetune) or starts over (collect, evaluate), so nothing half-written is ever read as a result.
"""

from __future__ import annotations

import contextlib
import csv
import json
import os
import socket
import sys
import time
import traceback
from collections.abc import Callable, Iterator
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

from dcwm_pipeline import claims
from dcwm_pipeline.sweep.spec import Job

TEST_KILL_ENV = "DCWM_SWEEP_TEST_KILL"  # "<task>/<seed>/<stage>:<marker file>": see _test_kill_once


def plain(value: Any) -> Any:
    """JSON's view of a value (tuples → lists), so options compare equal after a round trip through `done`."""
    return json.loads(json.dumps(value, default=str))


def read_done(job_dir: Path) -> dict[str, Any] | None:
    path = job_dir / "done"
    if not path.is_file():
        return None
    try:
        return json.loads(path.read_text())
    except (OSError, json.JSONDecodeError):
        return None  # written atomically, so a bad one was damaged later: run the job again


def _write_done(job_dir: Path, record: dict[str, Any]) -> None:
    tmp = job_dir / "done.partial"
    with open(tmp, "w") as fh:
        json.dump(record, fh, indent=1)
        fh.flush()
        os.fsync(fh.fileno())
    os.replace(tmp, job_dir / "done")


def staging_log(job_dir: Path) -> Path:
    """Where a job's log is until its stage has set up its folder (pretrain/finetune/evaluate may replace the
    folder)."""
    return job_dir.parent / f".{job_dir.name}.log.txt"


def log_path(job_dir: Path) -> Path:
    """The log of the job's latest attempt."""
    final, staging = job_dir / "log.txt", staging_log(job_dir)
    return (
        staging
        if staging.exists() and (not final.exists() or staging.stat().st_mtime > final.stat().st_mtime)
        else final
    )


@contextlib.contextmanager
def _job_log(job_dir: Path) -> Iterator[Callable[[], None]]:
    """Send this process's stdout and stderr (file descriptors too: MuJoCo, warnings) to the job's log.

    Yields `place()`, which moves the log into the job folder once the stage has created it; every attempt appends."""
    job_dir.parent.mkdir(parents=True, exist_ok=True)
    final, staging = job_dir / "log.txt", staging_log(job_dir)
    if final.exists() and not staging.exists():
        os.replace(final, staging)  # the earlier attempts' log, kept and appended to
    fh = open(staging, "a", buffering=1)
    fh.write(f"==== {datetime.now(UTC):%Y-%m-%d %H:%M:%S} UTC, {socket.gethostname()} pid {os.getpid()}\n")
    fh.flush()
    sys.stdout.flush()
    sys.stderr.flush()
    saved = os.dup(1), os.dup(2)
    os.dup2(fh.fileno(), 1)
    os.dup2(fh.fileno(), 2)
    placed = False

    def place() -> None:
        nonlocal placed
        if not placed and job_dir.is_dir():
            os.replace(staging, final)
            placed = True

    try:
        yield place
    except BaseException:
        traceback.print_exc(file=fh)
        raise
    finally:
        sys.stdout.flush()
        sys.stderr.flush()
        os.dup2(saved[0], 1)
        os.dup2(saved[1], 2)
        os.close(saved[0])
        os.close(saved[1])
        fh.close()
        job_dir.mkdir(parents=True, exist_ok=True)
        place()


def _test_kill_once(job: Job) -> None:
    """Test hook: with DCWM_SWEEP_TEST_KILL="<task>/<seed>/<stage>:<marker>", that job's process dies (os._exit)
    mid-run the first time, leaving the marker; later attempts run normally. Unset, it does nothing."""
    spec = os.environ.get(TEST_KILL_ENV)
    if not spec:
        return
    key, _, marker = spec.rpartition(":")
    if key == job.key and not os.path.exists(marker):
        Path(marker).write_text(f"killed {job.key} pid {os.getpid()}\n")
        os._exit(137)


def run_job(
    out: str,
    job: Job,
    options: dict[str, Any],
    upstream: dict[str, Any] | None,
    ship: bool = False,
    *also: dict[str, Any],
) -> dict[str, Any]:
    """Run one stage (or return its record if it is already done with these options); its record, also in `done`.

    `ship` (a cluster without shared storage): the record also carries this job's folder and its upstream's
    (see transfer.py), and the upstream folders this node lacks are written from the upstream's record first.
    `also`: the records of the other jobs it needs (a multi-task pretrain: every other task's collect), pooled with
    the upstream's into one (`upstreams` their folders, `result.datasets` all their datasets)."""
    from dcwm_pipeline.sweep.transfer import FILES_KEY, pack, unpack

    job_dir = job.dir(Path(out))
    records = []
    for record in (upstream, *also):
        if record is not None and FILES_KEY in record:
            unpack(record[FILES_KEY])
            record = {k: v for k, v in record.items() if k != FILES_KEY}
        records.append(record)
    upstream = records[0]
    if also:
        upstream = {
            **upstream,
            "upstreams": [r["dir"] for r in records],
            "result": {"datasets": [d for r in records for d in r["result"]["datasets"]]},
        }
    # The job's folder is claimed for the job's life. The driver holds the sweep folder's, so another holder can only
    # be an attempt whose driver died and left it running: wait for it, then take its `done` if it wrote one.
    with claims.claim(claims.folder_claim(job_dir), f"sweep job {job.key}", wait=True):
        record = read_done(job_dir)
        if record is None or record.get("options") != plain(options):
            record = _run(job, job_dir, options, upstream)
    if ship:
        return {**record, FILES_KEY: {**chain_files(upstream), **pack([job_dir])}}
    return record


def chain_files(upstream: dict[str, Any] | None) -> dict[str, bytes]:
    """The upstream's folder and those it started from, packed from this node (they are here: this job ran on them)."""
    from dcwm_pipeline.sweep.transfer import pack

    dirs, todo = [], [upstream]
    while todo:
        record = todo.pop()
        if record is None:
            continue
        dirs.append(Path(record["dir"]))
        # a multi-task pretrain: several
        ups = record.get("upstreams") or ([record["upstream"]] if record.get("upstream") else [])
        todo += [read_done(Path(u)) for u in ups]
    return pack([d for d in dict.fromkeys(dirs) if (d / "done").is_file()])


def _run(job: Job, job_dir: Path, options: dict[str, Any], upstream: dict[str, Any] | None) -> dict[str, Any]:
    """The stage itself, its log around it, and `done` written last."""
    import torch

    from dcwm_pipeline.runtime import keep_freed_memory

    torch.set_num_threads(1)  # one core per job: several torch processes on the same cores must not spin
    keep_freed_memory()  # as the `dcwm` CLI: large tensors' memory reused, not mapped afresh
    t0, cpu0 = time.perf_counter(), time.process_time()
    with _job_log(job_dir) as place:
        print(f"{job.key}: {json.dumps(plain(options))}", flush=True)
        ticks = {"n": 0}

        def tick(*_: Any) -> None:  # each episode / update of the stage: its folder exists now
            if ticks["n"] == 0:
                place()
                _test_kill_once(job)
            ticks["n"] += 1

        result = STAGES[job.stage](job, job_dir, options, upstream, tick)
        print(f"{job.key}: done in {time.perf_counter() - t0:.1f} s", flush=True)
    record = {
        "task": job.task,
        "seed": job.seed,
        "stage": job.stage,
        "arm": job.arm,
        "options": plain(options),
        "upstream": upstream["dir"] if upstream else None,
        **({"upstreams": upstream["upstreams"]} if upstream and "upstreams" in upstream else {}),
        "dir": str(job_dir),
        "seconds": time.perf_counter() - t0,
        "core_seconds": time.process_time() - cpu0,
        "finished": f"{datetime.now(UTC):%Y-%m-%dT%H:%M:%SZ}",
        "host": socket.gethostname(),
        "result": plain(result),
    }
    _write_done(job_dir, record)
    return record


def _collect(
    job: Job, job_dir: Path, options: dict[str, Any], upstream: dict[str, Any] | None, tick: Callable[..., None]
) -> dict[str, Any]:
    from dcwm_pipeline.collect import CollectConfig, collect
    from dcwm_pipeline.config import build

    datasets, sources = [], []
    for source in options["sources"]:
        if "dataset" in source:  # the user's own dataset: checked and handed on as it is
            sources.append(_given_dataset(job, source["dataset"]))
            datasets += sources[-1]["paths"]
            tick()
            continue
        # an unfinished attempt's files go
        cfg = build(CollectConfig, {**source, "out": str(job_dir), "overwrite": True})
        res = collect(cfg, on_episode=tick)
        datasets += [str(p.resolve()) for p in res.paths]
        sources.append(
            {
                "paths": [str(p.resolve()) for p in res.paths],
                "episodes": res.episodes,
                "steps": res.steps,
                "success_rate": res.success_rate,
            }
        )
    return {"datasets": datasets, "sources": sources}


def _given_dataset(job: Job, path: str) -> dict[str, Any]:
    """A collect source that is a dataset the user has: read through dcwm's readers (every episode checked, as
    training will read it) and of the job's task; its record as a collected one's."""
    from dcwm_pipeline.data.sources import load_datasets

    data = load_datasets([path], expect_env=job.task)
    return {
        "paths": [path],
        "episodes": len(data.episodes),
        "steps": int(sum(ep.length for ep in data.episodes)),
        "success_rate": float(sum(ep.success_any for ep in data.episodes) / max(1, len(data.episodes))),
        "given": True,
    }


def _pretrain(
    job: Job, job_dir: Path, options: dict[str, Any], upstream: dict[str, Any] | None, tick: Callable[..., None]
) -> dict[str, Any]:
    from dcwm_pipeline.training.offline import pretrain, pretrain_config

    assert upstream is not None  # spec.check_options refuses a pretrain with no collect
    resume = (job_dir / "checkpoints" / "last").exists()  # an attempt killed after a checkpoint continues from it
    cfg = pretrain_config(
        **options,
        datasets=tuple(upstream["result"]["datasets"]),
        out=str(job_dir),
        seed=job.seed,
        resume=resume,
        overwrite=not resume,
    )
    res = pretrain(cfg, on_step=tick)
    keep = ("heldout_next_code_acc", "heldout_reward_mae", "next_code_acc", "consistency_loss", "q_mean")
    return {
        "run_dir": str(res.run_dir.resolve()),
        "steps": res.step,
        "resumed": resume,
        "metrics": {k: float(res.metrics[k]) for k in keep if k in res.metrics},
        **({"tasks": list(res.tasks), "heldout_per_task": res.heldout_per_task} if res.tasks else {}),
    }


def finetune_evaluations(run_dir: Path) -> list[dict[str, float]]:
    """The evaluations a fine-tuning run logged: env step, success_any, success_final, return."""
    with open(run_dir / "metrics.csv", newline="") as fh:
        return [
            {
                "env_step": int(float(r["env_step"])),
                "success_any": float(r["eval_success_any"]),
                "success_final": float(r["eval_success_final"]),
                "return": float(r["eval_return"]),
            }
            for r in csv.DictReader(fh)
            if r.get("eval_success_any")
        ]


def _finetune(
    job: Job, job_dir: Path, options: dict[str, Any], upstream: dict[str, Any] | None, tick: Callable[..., None]
) -> dict[str, Any]:
    from dcwm_pipeline.agent.checkpoint import read_checkpoint_info
    from dcwm_pipeline.training.online import finetune, finetune_config

    if "peer" in options:  # a model-free peer arm (sweep/peer_jobs.py)
        from dcwm_pipeline.sweep.peer_jobs import finetune_peer

        return {**finetune_peer(job, job_dir, options, upstream, tick), "evaluations": finetune_evaluations(job_dir)}
    resume = (job_dir / "checkpoints" / "last").exists()
    if upstream and upstream["stage"] == "collect":  # the sweep's checkpoint, with the task's episodes (few-shot)
        start = {"datasets": (*options.get("datasets", ()), *upstream["result"]["datasets"])}
    elif upstream:  # its upstream's agent
        start = {"checkpoint": upstream["result"]["run_dir"]}
    elif options.get("checkpoint"):  # the sweep's checkpoint, already in its options (spec.start_checkpoint)
        start = {}
    else:
        start = {"from_scratch": True}
    options = {k: v for k, v in options.items() if k not in start}
    checkpoint = start.get("checkpoint") or options.get("checkpoint")
    info = read_checkpoint_info(checkpoint) if checkpoint else None  # read once, for the config and the run
    cfg = finetune_config(
        info, **options, **start, task=job.task, out=str(job_dir), seed=job.seed, resume=resume, overwrite=not resume
    )
    res = finetune(cfg, on_episode=tick, start=info)
    return {
        "run_dir": str(Path(res["run_dir"]).resolve()),
        "env_steps": res["env_steps"],
        "episodes": res["episodes"],
        "from_scratch": cfg.from_scratch,
        "resumed": resume,
        "act": res["act"],
        "evaluations": finetune_evaluations(job_dir),
    }


def _evaluate(
    job: Job, job_dir: Path, options: dict[str, Any], upstream: dict[str, Any] | None, tick: Callable[..., None]
) -> dict[str, Any]:
    from dcwm_pipeline.config import build
    from dcwm_pipeline.evaluation.evaluate import EvaluateConfig, evaluate

    # its upstream's agent, else the sweep's checkpoint (in its options); spec.check_options refuses one with neither
    checkpoint = upstream["result"]["run_dir"] if upstream else options["checkpoint"]
    cfg = build(
        EvaluateConfig, {**options, "task": job.task, "checkpoint": checkpoint, "out": str(job_dir), "overwrite": True}
    )
    info = evaluate(cfg, on_episode=tick)
    return {
        "aggregate": info["aggregate"],
        "baselines": info["baselines"],
        "online_env_steps": info["protocol"]["online_env_steps"],
        "episodes": [{k: e[k] for k in ("seed", "success_any", "success_final", "return")} for e in info["episodes"]],
        "checkpoint": checkpoint,
    }


STAGES: dict[str, Callable[..., dict[str, Any]]] = {
    "collect": _collect,
    "pretrain": _pretrain,
    "finetune": _finetune,
    "evaluate": _evaluate,
}
