"""The exception types for errors a user can cause, and the exit codes every command uses.

The CLI turns a `DcwmError` into a single line on stderr and exit code 2. A full disk, a read-only folder or
a denied permission is a user error too (one line naming the path, exit 2). `validate` exits 1 when the data
has problems. Anything else is a bug: one line `internal error: …` naming a log file with the traceback, exit 3.
"""

EXIT_OK = 0
EXIT_DATA_PROBLEMS = 1  # `datasets validate`: the data has problems (`doctor`: a check failed)
EXIT_USER_ERROR = 2  # a bad flag value, a bad file given by the user, a full disk, a read-only folder
EXIT_INTERNAL_ERROR = 3  # a bug in dcwm or a library: the traceback is written to a log file
EXIT_INTERRUPTED = 130  # Ctrl-C


class DcwmError(Exception):
    """Bad input: unknown task, corrupt file, shape mismatch, existing output, missing system library."""


class DamagedDataError(DcwmError):
    """Data that was finished but no longer reads back as written (changed or damaged after writing).

    `validate` lists it as a problem of the data (exit 1); every other reader refuses the file, rather than
    skip what it cannot read.
    """

    def __init__(self, path: object, problem: str) -> None:
        super().__init__(f"{path} is damaged: {problem}; `dcwm datasets validate {path}` lists every problem")
        self.problem = problem


def short(exc: BaseException, limit: int = 160) -> str:
    """A library's message in a few words: its first line, without a KeyError's quotes, cut at `limit`.

    Never a traceback: libraries (h5py, datasets, yaml) put theirs, or a dump of the input, after the first line.
    """
    text = str(exc.args[0]) if isinstance(exc, KeyError) and exc.args else str(exc)
    lines = [line.strip() for line in text.splitlines() if line.strip()]
    first = lines[0] if lines else type(exc).__name__
    return first if len(first) <= limit else first[: limit - 1] + "…"


_DISK_FULL = ("No space left on device", "errno = 28", "Disk quota exceeded")
_READ_ONLY = ("Read-only file system", "errno = 30")
_DENIED = ("Permission denied", "errno = 13")


def environment_problem(exc: BaseException, path: object = None) -> str | None:
    """A full disk, a read-only file system or a denied permission anywhere in `exc`'s chain, as one
    sentence naming the path (the exception's own, else `path`); None for anything else.

    h5py and other C libraries report these as OSError/RuntimeError without an errno, only in the text.
    """
    import errno as E

    seen: set[int] = set()
    while exc is not None and id(exc) not in seen:
        seen.add(id(exc))
        code = exc.errno if isinstance(exc, OSError) else None
        text = str(exc)
        where = getattr(exc, "filename", None) or path
        if path and ".partial" in str(where):  # a temporary name: name the output the user asked for
            where = path
        at = f" ({where})" if where else ""
        if code in (E.ENOSPC, E.EDQUOT) or any(s in text for s in _DISK_FULL):
            return (
                f"disk full: no space left on device{' writing ' + str(where) if where else ''}; free some space and "
                "run it again (finished episodes and checkpoints are kept)"
            )
        if code == E.EROFS or any(s in text for s in _READ_ONLY):
            return f"read-only file system{at}: give an --out on a writable disk"
        if code in (E.EACCES, E.EPERM) or any(s in text for s in _DENIED):
            return f"permission denied{at}"
        exc = exc.__cause__ or exc.__context__
    return None
