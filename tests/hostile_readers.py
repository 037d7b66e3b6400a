"""Running every reader on a hostile-input case (issue 14) and judging what it does.

A reader passes a case when it succeeds or raises a one-line DcwmError, within a time limit (a FIFO that blocks
in C or Rust code is unblocked by a watchdog process and counted as a hang), within a memory cap (a hostile
declared size fails here with MemoryError instead of taking the machine's memory), without changing anything
outside its output folder and without leaving a `.partial` behind; a hostile value must also be refused
(`Case.must_refuse`). `tests/hostile_corpus.py` builds the cases.
"""

from __future__ import annotations

import os
import shutil
import signal
import sys
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from hostile_corpus import ACT, OBS, Case


class Hang(Exception):
    """A reader ran past its time limit (raised by SIGALRM)."""


def _alarm(signum, frame):  # noqa: ARG001
    raise Hang()


def dataset_readers(path: Path, out: Path) -> list[tuple[str, Callable[[], Any]]]:
    from dcwm_pipeline.data import open_dataset
    from dcwm_pipeline.data.convert import convert_dataset
    from dcwm_pipeline.data.sources import load_datasets
    from dcwm_pipeline.data.stats import dataset_stats
    from dcwm_pipeline.data.summary import summarize, validate

    def inspect():
        with open_dataset(path) as r:
            summarize(r)

    def check():
        with open_dataset(path, allow_damaged=True) as r:
            validate(r)

    def stats():
        with open_dataset(path) as r:
            dataset_stats(r)

    def convert():
        fmt = "mcap" if path.suffix == ".hdf5" else "hdf5"
        convert_dataset(path, fmt, out / f"converted.{fmt}")

    return [
        ("inspect", inspect),
        ("validate", check),
        ("stats", stats),
        ("load_datasets", lambda: load_datasets([path])),
        ("convert", convert),
    ]


def checkpoint_readers(path: Path, out: Path) -> list[tuple[str, Callable[[], Any]]]:
    from dcwm_pipeline import agent as ag
    from dcwm_pipeline.agent import checkpoint as ck

    def replay():
        arrays = ck.read_checkpoint_info(path).replay_arrays()
        if arrays is not None:
            from dcwm_pipeline.data.replay import ReplayBuffer

            ReplayBuffer(OBS, ACT, 1, 1, 0.9).load_state_arrays(arrays)

    return [
        ("read_checkpoint_info", lambda: ck.read_checkpoint_info(path)),
        ("load_checkpoint", lambda: ag.load_checkpoint(path, device="cpu")),
        ("load_agent", lambda: ag.load_agent(path, device="cpu")),
        ("load_replay", replay),
    ]


def config_readers(case: Case, out: Path) -> list[tuple[str, Callable[[], Any]]]:
    from dcwm_pipeline.agent.config import load_agent_config
    from dcwm_pipeline.config import build, parse_overrides

    if case.kind == "agent_set":
        return [
            ("agent --set", lambda: load_agent_config("tiny", parse_overrides([case.values["set"]]), recipe="paper"))
        ]
    values = {k: v for k, v in case.values.items() if k != "command"}
    command = case.values["command"]

    def run():
        if command == "pretrain":
            from dcwm_pipeline.training.offline import pretrain_config

            return pretrain_config(datasets=("x.hdf5",), **values)
        if command == "finetune":
            from dcwm_pipeline.training.online import finetune_config

            return finetune_config(task="mw/reach-v3", from_scratch=True, **values)
        if command == "env":
            from dcwm_pipeline.envs import load_env_config

            return load_env_config("mw", values)
        from dcwm_pipeline.config import check_values  # the ranges the CLI checks for collect and evaluate

        if command == "collect":
            from dcwm_pipeline.collect import CollectConfig

            return check_values(CollectConfig(**values))
        from dcwm_pipeline.evaluation.evaluate import EvaluateConfig

        return check_values(EvaluateConfig(policy="scripted", task="mw/reach-v3", **values))

    del build
    return [(f"{command} flags", run)]


def readers_for(case: Case, out: Path) -> list[tuple[str, Callable[[], Any]]]:
    if case.kind in ("hdf5", "mcap", "lerobot", "path"):
        return dataset_readers(case.path, out)
    if case.kind == "checkpoint":
        return checkpoint_readers(case.path, out)
    return config_readers(case, out)


def snapshot(folder: Path, skip: Path) -> dict[str, tuple[int, int]]:
    """Every path under `folder` except `skip` and what is under it, with size and mtime (FIFOs are not opened)."""
    out = {}
    for dirpath, dirnames, filenames in os.walk(folder):
        dirnames[:] = [d for d in dirnames if Path(dirpath) / d != skip]
        for name in dirnames + filenames:
            p = Path(dirpath) / name
            st = p.lstat()
            out[str(p)] = (st.st_size, st.st_mtime_ns if not p.is_dir() else 0)
    return out


@dataclass
class Failure:
    case: str
    reader: str
    what: str  # "hang", "<Type>: message", "multi-line message", "wrote outside --out", "left a partial"


class memory_cap:
    """Cap this process's address space at its current size + `extra` bytes while a reader runs, so a hostile
    declared size fails with MemoryError here instead of taking the machine's memory from everyone."""

    def __init__(self, extra: int = 3 << 30) -> None:
        self.extra = extra

    def __enter__(self) -> None:
        import resource

        self.old = resource.getrlimit(resource.RLIMIT_AS)
        size = int(Path("/proc/self/statm").read_text().split()[0]) * os.sysconf("SC_PAGE_SIZE")
        hard = self.old[1]
        cap = size + self.extra if hard == resource.RLIM_INFINITY else min(hard, size + self.extra)
        resource.setrlimit(resource.RLIMIT_AS, (cap, hard))

    def __exit__(self, *exc) -> None:
        import resource

        resource.setrlimit(resource.RLIMIT_AS, self.old)


_WATCHDOG = """
import os, stat, sys, time
time.sleep(float(sys.argv[2]))
print("fired", flush=True)
for _ in range(100):  # until the reader has gone past every FIFO
    for d, _s, files in os.walk(sys.argv[1]):
        for n in files:
            p = os.path.join(d, n)
            try:
                if stat.S_ISFIFO(os.lstat(p).st_mode):
                    os.close(os.open(p, os.O_WRONLY | os.O_NONBLOCK))
            except OSError:
                pass
    time.sleep(0.05)
"""


def _fifo_watchdog(case: Case, timeout: float):
    """For a case with a FIFO: a separate process that, past `timeout`, opens every FIFO for writing and closes
    it, so a reader blocked opening one (in C or Rust code holding the GIL, where no signal or thread reaches)
    gets end-of-file and returns; the case is then reported as a hang instead of lasting forever."""
    import stat as st
    import subprocess

    if case.path is None:
        return None
    folder = case.path if case.path.is_dir() and not case.path.is_symlink() else case.path.parent
    has_fifo = any(st.S_ISFIFO(os.lstat(os.path.join(d, n)).st_mode) for d, _s, files in os.walk(folder) for n in files)
    if not has_fifo:
        return None
    return subprocess.Popen(
        [sys.executable, "-c", _WATCHDOG, str(folder), str(timeout)], stdout=subprocess.PIPE, text=True
    )


def _fired(helper) -> bool:
    if helper is None:
        return False
    if helper.poll() is None:
        helper.kill()
    out, _ = helper.communicate()
    return "fired" in (out or "")


def run_case(case: Case, root: Path, timeout: float = 8.0) -> list[Failure]:
    """Run every reader on `case`; a failure is anything but success or a one-line DcwmError, or a hang, or a
    write outside its output folder, or an output left half-written."""
    from dcwm_pipeline.errors import DcwmError

    failures = []
    out = root / "out" / case.name.replace("/", "_")
    accepted = []
    out.mkdir(parents=True, exist_ok=True)
    before = snapshot(root, out)
    for name, reader in readers_for(case, out):
        if out.exists():
            shutil.rmtree(out)
        out.mkdir(parents=True)
        helper = _fifo_watchdog(case, timeout)
        old = signal.signal(signal.SIGALRM, _alarm)
        signal.setitimer(signal.ITIMER_REAL, timeout + 2)
        error: BaseException | None = None
        try:
            with memory_cap():
                reader()
        except BaseException as exc:  # noqa: BLE001 - judged below; Ctrl-C stops the run
            if isinstance(exc, KeyboardInterrupt):
                raise
            error = exc
        finally:
            signal.setitimer(signal.ITIMER_REAL, 0)
            signal.signal(signal.SIGALRM, old)
        if _fired(helper) or isinstance(error, Hang):
            failures.append(Failure(case.name, name, f"hang (> {timeout:g} s)"))
        elif isinstance(error, DcwmError):
            if "\n" in str(error) or "Traceback" in str(error):
                failures.append(Failure(case.name, name, f"multi-line message: {str(error)[:200]!r}"))
        elif error is not None:  # MemoryError, SystemExit, any other exception: not a one-line user error
            first = str(error).splitlines()[0][:200] if str(error) else ""
            failures.append(Failure(case.name, name, f"{type(error).__name__}: {first}"))
        if error is None:
            accepted.append(name)
        left = [p.name for p in out.rglob("*") if "partial" in p.name]
        if left:
            failures.append(Failure(case.name, name, f"left {left[0]} behind"))
    after = snapshot(root, out)
    if before != after:
        changed = sorted(set(before.items()) ^ set(after.items()))
        failures.append(Failure(case.name, "any", f"changed outside its output folder: {changed[0][0]}"))
    runs = len(readers_for(case, out))
    if (case.must_refuse == "all" and accepted) or (case.must_refuse == "any" and len(accepted) == runs):
        failures.append(Failure(case.name, ", ".join(accepted), "accepted without complaint"))
    return failures
