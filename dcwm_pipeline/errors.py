"""The one exception type for errors a user can cause.

The CLI turns a `DcwmError` into a single line on stderr and exit code 2; any other exception is a bug
and is allowed to show its traceback.
"""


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
