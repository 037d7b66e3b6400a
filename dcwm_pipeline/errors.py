"""The one exception type for errors a user can cause.

The CLI turns a `DcwmError` into a single line on stderr and exit code 2; any other exception is a bug
and is allowed to show its traceback.
"""


class DcwmError(Exception):
    """Bad input: unknown task, corrupt file, shape mismatch, existing output, missing system library."""
