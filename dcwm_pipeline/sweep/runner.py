"""The grid on Ray: one task per (task, seed, stage) at one CPU and one torch thread, chained by ObjectRefs.

With no address a local Ray on `workers` CPUs starts and stops with the sweep; with one, the sweep joins that
cluster. Results are files in the sweep folder; where some node cannot see it, they travel inside the jobs'
records instead (transfer.py). Jobs done in an earlier run (their `done`
file, with the same options) are not submitted again; a failed or killed job is retried `spec.retries` times by
Ray and then reported, and only the jobs that start from it are held back.
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable
from contextlib import ExitStack
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

from dcwm_pipeline import run_folder
from dcwm_pipeline.data.hub import is_hub_path
from dcwm_pipeline.errors import DcwmError
from dcwm_pipeline.sweep.jobs import (
    TEST_KILL_ENV,
    chain_files,
    log_path,
    plain,
    read_done,
    run_job,
    staging_log,
)
from dcwm_pipeline.sweep.spec import Job, SweepSpec, extra_upstreams, job_options, plan
from dcwm_pipeline.sweep.transfer import FILES_KEY, unpack

STATES = ("queued", "running", "done", "skipped", "failed", "blocked")


@dataclass
class JobState:
    job: Job
    upstream: Job | None
    options: dict[str, Any]
    state: str = "queued"  # queued → running → done | failed; skipped (done before); blocked (its upstream failed)
    record: dict[str, Any] | None = None
    error: str | None = None
    log: Path | None = None
    submitted: float = 0.0
    ref: Any = None  # its Ray ObjectRef, while it runs
    also: tuple[
        Job, ...
    ] = ()  # the jobs it needs beside its upstream (a multi-task pretrain: the other tasks' collects)

    @property
    def upstreams(self) -> tuple[Job, ...]:
        return ((self.upstream,) if self.upstream is not None else ()) + self.also


@dataclass
class SweepRun:
    """What a sweep did: every job's state, and the wall clock."""

    out: Path
    jobs: list[JobState]
    seconds: float = 0.0
    workers: int = 0
    overhead: dict[str, float] = field(default_factory=dict)
    blind_nodes: list[str] = field(default_factory=list)  # nodes that do not see `out`: results are shipped

    def count(self, state: str) -> int:
        return sum(j.state == state for j in self.jobs)

    @property
    def failed(self) -> list[JobState]:
        return [j for j in self.jobs if j.state == "failed"]

    def eta_seconds(self) -> float | None:
        """Remaining wall clock: each unfinished job at its stage's mean duration so far, spread over the workers."""
        times: dict[str, list[float]] = {}
        for j in self.jobs:
            if j.record is not None:
                times.setdefault(j.job.stage, []).append(j.record["seconds"])
        left = [j for j in self.jobs if j.state in ("queued", "running")]
        if not left:
            return 0.0
        if any(j.job.stage not in times for j in left):
            return None
        now = time.time()
        total = 0.0
        for j in left:
            mean = sum(times[j.job.stage]) / len(times[j.job.stage])
            total += max(0.0, mean - (now - j.submitted)) if j.state == "running" else mean
        return total / max(1, min(self.workers, len(left)))


def prepare(spec: SweepSpec, out: Path) -> SweepRun:
    """The grid's jobs with their options; done ones marked skipped. A done job with other options is refused."""
    out = Path(out).resolve()
    states = []
    clash = []
    for job, up in plan(spec, out):
        opts = job_options(spec, job, up)
        st = JobState(job, up, opts, also=extra_upstreams(spec, job, out))
        done = read_done(job.dir(out))
        if done is not None:
            if done.get("options") != plain(opts):
                clash.append(job.key)
            st.state, st.record = "skipped", done
        states.append(st)
    if clash:
        raise DcwmError(
            f"{out} holds {len(clash)} job(s) done with other options (first: {clash[0]}); give the same options or "
            "another --out"
        )
    return SweepRun(out, states)


def _env_vars() -> dict[str, str]:
    """The workers' environment: one OpenMP/MKL thread per job (and the test hook, when a test sets it)."""
    env = {"OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}
    if os.environ.get(TEST_KILL_ENV):
        env[TEST_KILL_ENV] = os.environ[TEST_KILL_ENV]
    return env


def _check_reachable(address: str, timeout_s: float = 5.0) -> None:
    """A HOST:PORT (or ray://HOST:PORT) that nothing listens on is one line now, not minutes of Ray's reconnects."""
    import socket

    hostport = address.removeprefix("ray://")
    host, sep, port = hostport.rpartition(":")
    if address == "auto" or not sep or not port.isdigit():
        return
    try:
        socket.create_connection((host, int(port)), timeout=timeout_s).close()
    except OSError as exc:
        raise DcwmError(
            f"cannot reach the Ray cluster at {address} ({exc.strerror or exc}); start it with `ray start --head` "
            "there, or leave out --address for a local Ray"
        ) from None


def blind_nodes(out: Path) -> list[str]:
    """The live nodes of the cluster that do not see the sweep folder (a probe file written here, looked for there)."""
    import uuid

    import ray
    from ray.util.scheduling_strategies import NodeAffinitySchedulingStrategy

    probe = Path(out) / f".probe-{uuid.uuid4().hex}"
    probe.write_text("")
    try:
        sees = ray.remote(num_cpus=0)(os.path.exists)
        nodes = [n for n in ray.nodes() if n.get("Alive")]
        refs = [
            sees.options(scheduling_strategy=NodeAffinitySchedulingStrategy(n["NodeID"], soft=False)).remote(str(probe))
            for n in nodes
        ]
        return [n["NodeManagerAddress"] for n, ok in zip(nodes, ray.get(refs, timeout=120)) if not ok]
    finally:
        probe.unlink(missing_ok=True)


def _one_line(exc: BaseException) -> str:
    """The original error of a Ray task failure, on one line."""
    cause = getattr(exc, "cause", None) or exc
    text = str(cause).strip().splitlines()
    if type(exc).__name__ in ("WorkerCrashedError", "NodeDiedError", "OutOfMemoryError"):
        return f"{type(exc).__name__}: the worker process died (killed, or out of memory)"
    return f"{type(cause).__name__}: {text[-1] if text else ''}"[:300]


def run_sweep(
    spec: SweepSpec,
    out: Path,
    workers: int | None = None,
    address: str | None = None,
    on_update: Callable[[SweepRun], None] | None = None,
    poll_s: float = 0.5,
) -> SweepRun:
    """Run every unfinished job of the grid on Ray and wait for all; `on_update(run)` after each poll of the jobs.
    The sweep folder is claimed until it returns: a second driver on it is refused in one line."""
    with ExitStack() as held:
        run_folder.claimed(Path(out), "sweep", held)
        return _run_sweep(spec, out, workers, address, on_update, poll_s)


def _run_sweep(
    spec: SweepSpec,
    out: Path,
    workers: int | None,
    address: str | None,
    on_update: Callable[[SweepRun], None] | None,
    poll_s: float,
) -> SweepRun:
    import ray

    t0 = time.perf_counter()
    run = prepare(spec, out)
    if address:
        _check_reachable(address)
    run.out.mkdir(parents=True, exist_ok=True)
    (run.out / "sweep.yaml").write_text(yaml.safe_dump(spec.to_dict(), sort_keys=False))
    todo = [j for j in run.jobs if j.state == "queued"]
    started_here = False
    if todo:
        if address:
            try:
                ray.init(address=address, log_to_driver=False, logging_level="ERROR")
            except (OSError, RuntimeError, ValueError) as exc:  # nothing there, a wrong port, a refused token
                first = (str(exc).strip().splitlines() or [type(exc).__name__])[0]
                raise DcwmError(f"cannot join the Ray cluster at {address}: {first}") from None
            started_here = True
        elif not ray.is_initialized():
            # "local": a new Ray of our own, even where `ray start` left a cluster running. The jobs log to their
            # folders, so Ray's own start-up lines stay out of the console.
            ray.init(
                address="local",
                num_cpus=workers or os.cpu_count() or 1,
                include_dashboard=False,
                log_to_driver=False,
                logging_level="ERROR",
            )
            started_here = True
    try:
        if address and todo:
            run.blind_nodes = blind_nodes(run.out)  # then results travel in the records (transfer.py)
            if run.blind_nodes and spec.checkpoint is not None and not is_hub_path(spec.checkpoint):
                raise DcwmError(
                    f"{len(run.blind_nodes)} node(s) do not see {run.out}, so nor the local checkpoint "
                    f"{spec.checkpoint}: push it (dcwm agents push) and give it as hf://USER/NAME"
                )
        run.workers = int(ray.cluster_resources().get("CPU", 1)) if todo else (workers or 1)
        run.overhead["ray_start_s"] = time.perf_counter() - t0
        gpus = ray.cluster_resources().get("GPU", 0.0) if todo else 0.0
        task = ray.remote(run_job)
        by_key = {j.job.key: j for j in run.jobs}
        refs: dict[Any, JobState] = {}
        ship = bool(run.blind_nodes)

        def handed(job: Job) -> Any:
            """What a job gets of one it starts from: its Ray ref, or the record of one done before."""
            up = by_key.get(job.key)
            if up is None or up.state == "skipped":  # done before (maybe not in these stages)
                record = read_done(job.dir(run.out))
                return {**record, FILES_KEY: chain_files(record)} if ship else record
            return up.ref

        for st in todo:
            upstream = handed(st.upstream) if st.upstream is not None else None
            also = [handed(j) for j in st.also]  # top-level arguments: Ray hands each job its upstreams' records
            num_gpus = min(1.0, gpus / max(run.workers, 1)) if gpus and st.job.stage != "collect" else 0.0
            st.ref = task.options(
                num_cpus=1,
                num_gpus=num_gpus,
                max_retries=spec.retries,
                retry_exceptions=True,
                runtime_env={"env_vars": _env_vars()},
                name=st.job.key,
            ).remote(str(run.out), st.job, st.options, upstream, ship, *also)
            st.submitted = time.time()
            refs[st.ref] = st
        if on_update:
            on_update(run)
        pending = list(refs)
        while pending:
            ready, pending = ray.wait(pending, num_returns=1, timeout=poll_s)
            for ref in ready:
                st = refs[ref]
                try:
                    st.record = ray.get(ref)
                    if FILES_KEY in st.record:  # from a node without the sweep folder: write it here
                        unpack(st.record.pop(FILES_KEY))
                    st.state = "done"
                except Exception as exc:  # noqa: BLE001  a job's failure is reported, the grid goes on
                    up = _failed_upstream(st, by_key)
                    if up is not None:
                        st.state, st.error = "blocked", f"its {up.job.stage} failed"
                    else:
                        st.state, st.error = "failed", _one_line(exc)
                        st.log = log_path(st.job.dir(run.out))
            for st in (refs[r] for r in pending):  # started: its log was opened since it was submitted
                if st.state == "queued":
                    d = st.job.dir(run.out)
                    for p in (staging_log(d), d / "log.txt"):
                        if p.exists() and p.stat().st_mtime >= st.submitted - 1:
                            st.state = "running"
                            break
            if on_update:  # every poll, so a live view's ETA moves
                on_update(run)
        _settle_blocked(run)
    finally:
        if started_here:
            ray.shutdown()
    run.seconds = time.perf_counter() - t0
    if on_update:
        on_update(run)
    return run


def _settle_blocked(run: SweepRun) -> None:
    """A job reported failed because the job it starts from failed (Ray hands the error on) is 'blocked' instead."""
    by_key = {j.job.key: j for j in run.jobs}
    for st in run.jobs:  # upstream first: plan() orders the chain
        up = _failed_upstream(st, by_key)
        if st.state == "failed" and up is not None:
            st.state, st.error, st.log = "blocked", f"its {up.job.stage} failed", None


def _failed_upstream(st: JobState, by_key: dict[str, JobState]) -> JobState | None:
    """The first job this one needs that failed (or could not start)."""
    ups = [by_key.get(j.key) for j in st.upstreams]
    return next((u for u in ups if u is not None and u.state in ("failed", "blocked")), None)


def run_sequential(spec: SweepSpec, out: Path, on_update: Callable[[SweepRun], None] | None = None) -> SweepRun:
    """The same jobs one by one in this process, no Ray: the reference a Ray sweep's results are compared with."""
    with ExitStack() as held:
        run_folder.claimed(Path(out), "sweep", held)
        return _run_sequential(spec, out, on_update)


def _run_sequential(spec: SweepSpec, out: Path, on_update: Callable[[SweepRun], None] | None) -> SweepRun:
    t0 = time.perf_counter()
    run = prepare(spec, out)
    run.workers = 1
    by_key = {j.job.key: j for j in run.jobs}
    for st in run.jobs:
        if st.state != "queued":
            continue
        records = [(by_key[j.key].record if j.key in by_key else read_done(j.dir(run.out))) for j in st.upstreams]
        missing = next((j for j, r in zip(st.upstreams, records) if r is None), None)
        if missing is not None:
            st.state, st.error = "blocked", f"its {missing.stage} failed"
            continue
        upstream, also = (records[0], records[1:]) if records else (None, [])
        st.state = "running"
        try:
            st.record = run_job(str(run.out), st.job, st.options, upstream, False, *also)
            st.state = "done"
        except Exception as exc:  # noqa: BLE001
            st.state, st.error, st.log = "failed", _one_line(exc), log_path(st.job.dir(run.out))
        if on_update:
            on_update(run)
    run.seconds = time.perf_counter() - t0
    return run
