"""The code stays in the shape its tools give it: ruff's lint rules (pyproject.toml, lines ≤ 120 included) and its
formatter, over every Python file of the repository. Fix with `ruff format . && ruff check --fix .`."""

import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
RUFF = [sys.executable, "-m", "ruff"]


def test_ruff_lint_passes():
    run = subprocess.run(
        [*RUFF, "check", "--no-cache", "--output-format", "concise", "."], cwd=ROOT, capture_output=True, text=True
    )
    assert run.returncode == 0, run.stdout[-4000:] + run.stderr[-2000:]


def test_ruff_format_holds():
    run = subprocess.run([*RUFF, "format", "--no-cache", "--check", "."], cwd=ROOT, capture_output=True, text=True)
    assert run.returncode == 0, run.stdout[-4000:] + run.stderr[-2000:]
