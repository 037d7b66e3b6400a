"""Running `dcwm` as a user does (a subprocess) and checking the one-line error convention."""

import os
import subprocess
import sys

DCWM = [sys.executable, "-m", "dcwm_pipeline.cli.app"]


def run(*args, cwd=None, timeout=600):
    return subprocess.run([*DCWM, *map(str, args)], capture_output=True, text=True, cwd=cwd, timeout=timeout,
                          env={**os.environ, "COLUMNS": "200"})


def assert_user_error(result, fragment):
    """Exit code 2, no traceback, exactly one line on stderr, starting 'error:' and containing `fragment`."""
    assert result.returncode == 2, result.stdout + result.stderr
    assert "Traceback" not in result.stderr and "Traceback" not in result.stdout
    lines = [line for line in result.stderr.splitlines() if line.strip()]
    assert len(lines) == 1 and lines[0].startswith("error:") and fragment in lines[0], result.stderr
