"""Claims: one process at a time writes a run folder, a sweep folder or a dataset's files; a second is told who.

A claim is a kernel lock (`flock`) on a small file — `.dcwm-claim` inside a folder, `.<name>.dcwm-claim` beside a
dataset's files — taken before anything else is written and held until the command ends. The file says who holds
it (command, pid, host, since), so a refusal names the holder. The kernel releases the lock when its process exits,
however it exits (kill -9 included), so a claim left by a dead process is free at once: nothing to time out or
clean by hand, and `--resume` after a crash takes it over. The file is removed when its claim is released.

Within one process a claim is re-entrant: a sweep job claims its folder and runs the stage that claims it again.

Where the folder lies on a network filesystem, the lock is what the filesystem makes of `flock`: on Linux NFS
clients it becomes an NFS byte-range lock that the server holds for all hosts (a lost host's locks are freed when
its lease runs out, about 90 s on NFSv4); Lustre and BeeGFS need their `flock` mount option. A filesystem that
refuses locks (ENOLCK, EOPNOTSUPP) gets one warning and the command runs unguarded.
"""

from __future__ import annotations

import errno
import fcntl
import json
import os
import socket
import sys
from collections.abc import Iterator
from contextlib import contextmanager
from datetime import UTC, datetime
from pathlib import Path

from dcwm_pipeline.errors import DcwmError

FOLDER_CLAIM = ".dcwm-claim"  # inside a claimed folder; every "is this folder empty?" check ignores it
SUFFIX = ".dcwm-claim"
# The claims this process holds (lock file → depth): the kernel knows them only per open file, and a process that
# claims a folder again (a sweep job running its stage) must see its own claim, not a stranger's.
_held: dict[str, int] = {}
_unguarded_warned: list[bool] = []


class ClaimedError(DcwmError):
    """Another live process holds the claim."""


def folder_claim(folder: Path) -> Path:
    """The lock file of a folder's claim."""
    return Path(folder) / FOLDER_CLAIM


def file_claim(path: Path) -> Path:
    """The lock file of a claim on a file (or a dataset's files sharing a stem), beside it."""
    path = Path(path)
    return path.with_name(f".{path.name}{SUFFIX}")


def is_claim_file(path: Path) -> bool:
    return Path(path).name.endswith(SUFFIX)


def holder(lock: Path) -> str:
    """Who a lock file says holds it, in words: `dcwm finetune (pid 123 on host-a, since 2026-12-25 08:00:00 UTC)`."""
    try:
        info = json.loads(Path(lock).read_text())
        return (
            f"dcwm {info.get('command', '?')} (pid {info.get('pid', '?')} on {info.get('host', '?')}, since "
            f"{info.get('since', '?')})"
        )
    except (OSError, ValueError):
        return "another process (it has not written its name yet)"


def _lock(fd: int, wait: bool) -> bool:
    """flock the file; False when another process holds it (and `wait` is off). Raises OSError for no lock support."""
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | (0 if wait else fcntl.LOCK_NB))
        return True
    except BlockingIOError:
        return False
    except OSError as exc:
        if exc.errno in (errno.EAGAIN, errno.EACCES):
            return False
        raise


def _same_file(fd: int, lock: Path) -> bool:
    """Whether `lock` still names the file we locked (its holder may have removed it while we waited)."""
    try:
        a, b = os.fstat(fd), os.stat(lock)
    except FileNotFoundError:
        return False
    return (a.st_dev, a.st_ino) == (b.st_dev, b.st_ino)


@contextmanager
def claim(lock: Path, command: str, wait: bool = False, what: str | None = None) -> Iterator[None]:
    """Hold the claim `lock` (a path from `folder_claim` or `file_claim`) for the `with` block.

    Held by another live process: `wait` blocks until it is released, else a one-line ClaimedError naming the holder
    (`what`: how to name the claimed thing, default the lock's folder or file). The lock file's folder is created."""
    lock = Path(lock).absolute()
    key = str(lock)
    if key in _held:  # this process's own claim: nested
        _held[key] += 1
        try:
            yield
        finally:
            _held[key] -= 1
        return
    try:
        lock.parent.mkdir(parents=True, exist_ok=True)
    except (FileExistsError, NotADirectoryError):
        raise DcwmError(f"cannot create folder {lock.parent}: a file is in the way") from None
    fd = _acquire(lock, command, wait, what)
    _held[key] = 1
    try:
        yield
    finally:
        del _held[key]
        if fd is not None:
            try:
                if _same_file(fd, lock):
                    lock.unlink()  # before the unlock: a waiter then finds the name gone and locks a new file
            except OSError:
                pass
            os.close(fd)  # releases the lock


def _acquire(lock: Path, command: str, wait: bool, what: str | None) -> int | None:
    """The locked file's descriptor, its holder's record written; None on a filesystem without locks."""
    while True:
        fd = os.open(lock, os.O_RDWR | os.O_CREAT | os.O_CLOEXEC, 0o644)
        try:
            got = _lock(fd, wait)
        except OSError as exc:
            os.close(fd)
            if exc.errno in (errno.ENOLCK, errno.EOPNOTSUPP, errno.ENOSYS):
                if not _unguarded_warned:
                    _unguarded_warned.append(True)
                    print(
                        f"warning: {lock.parent} is on a filesystem without file locks; two dcwm commands on one "
                        "folder there are not told apart",
                        file=sys.stderr,
                    )
                return None
            raise
        if not got:
            os.close(fd)
            name = what or (
                str(lock.parent) if lock.name == FOLDER_CLAIM else str(lock.with_name(lock.name[1 : -len(SUFFIX)]))
            )
            raise ClaimedError(f"{name} is in use by {holder(lock)}; wait for it to finish, or give another --out")
        if _same_file(fd, lock):
            break
        os.close(fd)  # the holder we waited for removed the file: lock the one now there
    record = {
        "command": command,
        "pid": os.getpid(),
        "host": socket.gethostname(),
        "since": f"{datetime.now(UTC):%Y-%m-%d %H:%M:%S} UTC",
    }
    os.ftruncate(fd, 0)
    os.pwrite(fd, json.dumps(record).encode(), 0)
    return fd
