"""Exit codes (README "Exit codes"): 2 user errors, 1 the data has problems, 3 an internal error, 130 Ctrl-C;
always at most one line on stderr, never a traceback; a full disk, a read-only folder or a denied permission
is a user error naming the path.

Most checks run the app in this process (CliRunner, `invoke`). Two start a real `dcwm` process because the process is
the point: an internal error reaching the entry point `main()` (its guard, the log file, the exit status the shell
sees) and Ctrl-C as a real SIGINT arriving while a command works."""

from __future__ import annotations

import errno
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
from conftest import DCWM, invoke, stderr_lines
from dcwm_pipeline.cli import common
from dcwm_pipeline.cli.app import app
from typer.testing import CliRunner

from dcwm_pipeline.errors import DcwmError, environment_problem, short


@pytest.fixture
def dataset(tmp_path):
    from hostile_corpus import PLAIN, write_base

    from dcwm_pipeline.data import HDF5Writer

    return write_base(HDF5Writer, tmp_path / "d.hdf5", PLAIN)


def test_an_internal_error_is_one_line_exit_3_with_the_traceback_in_a_log(tmp_path, monkeypatch, dataset):
    monkeypatch.setenv("DCWM_CACHE", str(tmp_path / "cache"))

    def broken(reader):
        raise RuntimeError("boom\nsecond line of a library's dump")

    monkeypatch.setattr("dcwm_pipeline.cli.datasets.summarize", broken)
    result = CliRunner().invoke(app, ["datasets", "inspect", str(dataset)])
    assert result.exit_code == 3
    (line,) = stderr_lines(result)
    assert line.startswith("internal error: RuntimeError: boom (details: ") and "Traceback" not in result.stderr
    log = next((tmp_path / "cache" / "errors").glob("*.log"))
    assert str(log) in line and "Traceback" in log.read_text() and "broken" in log.read_text()


_BROKEN_MAIN = """
import sys
import dcwm_pipeline.cli.datasets as datasets
def broken(reader):
    raise RuntimeError("boom")
datasets.summarize = broken
from dcwm_pipeline.cli.app import main
sys.argv = ["dcwm", *sys.argv[1:]]
main()
"""


def test_an_internal_error_in_a_real_process_exits_3_naming_its_log(tmp_path, dataset):
    env = {**os.environ, "DCWM_CACHE": str(tmp_path / "cache"), "COLUMNS": "200"}
    result = subprocess.run(
        [sys.executable, "-c", _BROKEN_MAIN, "datasets", "inspect", str(dataset)],
        capture_output=True,
        text=True,
        env=env,
        timeout=300,
    )
    assert result.returncode == 3, result.stdout + result.stderr
    (line,) = stderr_lines(result)
    assert line.startswith("internal error: RuntimeError: boom (details: ") and "Traceback" not in result.stdout
    (log,) = (tmp_path / "cache" / "errors").glob("*.log")
    assert str(log) in line and "dcwm datasets inspect" in log.read_text() and "in broken" in log.read_text()


def test_sigint_to_a_running_collect_exits_130_and_keeps_what_it_finished(tmp_path):
    from dcwm_pipeline.data import open_dataset

    proc = subprocess.Popen(
        [*DCWM, "collect", "--episodes", "500", "--format", "mcap", "--out", str(tmp_path), "--name", "d"],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
    )
    path, deadline = tmp_path / "d.mcap", time.time() + 300  # generous: a loaded 2-core machine

    def finished() -> int:
        try:
            with open_dataset(path) as reader:
                return len(reader)
        except DcwmError:
            return 0

    while time.time() < deadline and not (path.exists() and finished() >= 2):
        assert proc.poll() is None, proc.stderr.read()
        time.sleep(0.2)
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=300)
    assert proc.returncode == 130, err
    lines = [line for line in err.splitlines() if line.strip()]
    assert lines[-1] == "interrupted: every finished episode/checkpoint is kept" and "Traceback" not in err, err
    assert finished() >= 2


@pytest.mark.parametrize(
    "code, fragment",
    [
        (errno.ENOSPC, "disk full: no space left on device writing"),
        (errno.EROFS, "read-only file system"),
        (errno.EACCES, "permission denied"),
    ],
)
def test_disk_full_read_only_and_permission_are_user_errors_naming_the_path(
    tmp_path, monkeypatch, dataset, code, fragment
):
    def failing(*args, **kwargs):
        raise OSError(code, "simulated", str(tmp_path / "out.mcap"))

    monkeypatch.setattr("dcwm_pipeline.data.convert.convert_dataset", failing)
    result = CliRunner().invoke(
        app, ["datasets", "convert", str(dataset), "--to", "mcap", "--out", str(tmp_path / "out.mcap")]
    )
    assert result.exit_code == 2
    (line,) = stderr_lines(result)
    assert line.startswith("error: ") and fragment in line and str(tmp_path / "out.mcap") in line


def test_library_errors_without_an_errno_are_recognised_by_their_text(tmp_path):
    h5py_style = RuntimeError(
        "Can't write data (file write failed: time = Wed, errno = 28, error message = 'No space left on device')"
    )
    assert "disk full" in environment_problem(h5py_style, tmp_path)
    wrapped = ValueError("writer failed")
    wrapped.__cause__ = OSError(errno.EROFS, "Read-only file system", "/ro/x")
    assert environment_problem(wrapped) == "read-only file system (/ro/x): give an --out on a writable disk"
    assert environment_problem(ValueError("other")) is None


def test_a_user_error_is_one_line_even_when_its_message_is_not(monkeypatch, dataset):
    def many_lines(reader):
        raise DcwmError("first\nsecond\n  third")

    monkeypatch.setattr("dcwm_pipeline.cli.datasets.summarize", many_lines)
    result = CliRunner().invoke(app, ["datasets", "inspect", str(dataset)])
    assert result.exit_code == 2 and stderr_lines(result) == ["error: first second third"]


def test_ctrl_c_is_exit_130(monkeypatch, dataset):
    def interrupted(reader):
        raise KeyboardInterrupt

    monkeypatch.setattr("dcwm_pipeline.cli.datasets.summarize", interrupted)
    assert CliRunner().invoke(app, ["datasets", "inspect", str(dataset)]).exit_code == 130


def test_the_guard_catches_what_escapes_every_command(tmp_path, monkeypatch, capsys):
    monkeypatch.setenv("DCWM_CACHE", str(tmp_path))

    def app_outside_commands():
        raise KeyError("registration")

    with pytest.raises(SystemExit) as exit_info:
        common.guarded(app_outside_commands)
    assert exit_info.value.code == 3
    assert capsys.readouterr().err.startswith("internal error: KeyError: registration (details: ")


def test_short_keeps_a_library_message_to_its_first_line():
    assert short(ValueError("first line\n  Traceback (most recent call last):\n  File x")) == "first line"
    assert short(KeyError("key")) == "key"
    assert len(short(ValueError("x" * 1000))) == 160


def test_finetune_resume_of_a_finished_run_says_it_is_complete_and_touches_nothing(tmp_path):
    from hostile_corpus import make_checkpoint

    from dcwm_pipeline.agent.checkpoint import read_checkpoint_info

    make_checkpoint(tmp_path / "run")  # a fine-tuning checkpoint at 12 env steps
    assert read_checkpoint_info(tmp_path / "run").check_resumable(tmp_path / "run").extra["env_steps"] == 12
    before = {p: (p.stat().st_mtime_ns, p.read_bytes()) for p in (tmp_path / "run").rglob("*") if p.is_file()}
    for steps in ("12", "10"):
        result = CliRunner().invoke(
            app,
            [
                "finetune",
                "--from-scratch",
                "--task",
                "mw/reach-v3",
                "--steps",
                steps,
                "--resume",
                "--out",
                str(tmp_path / "run"),
            ],
        )
        assert result.exit_code == 0 and result.stderr == "", result.output
        assert result.stdout.splitlines() == [
            f"{tmp_path / 'run'} is complete: it ran 12 of --steps {steps} env steps; give a larger --steps to "
            "continue it"
        ]
    assert {p: (p.stat().st_mtime_ns, p.read_bytes()) for p in (tmp_path / "run").rglob("*") if p.is_file()} == before


def test_a_video_appears_only_whole_and_a_failed_one_leaves_nothing(tmp_path, monkeypatch):
    import imageio.v2 as imageio

    from dcwm_pipeline.data.video import read_frame_count, write_mp4

    frames = np.zeros((4, 32, 32, 3), np.uint8)
    assert read_frame_count(write_mp4(tmp_path / "ok.mp4", frames, 10)) == 4
    real = imageio.get_writer

    def full_disk(*args, **kwargs):
        writer = real(*args, **kwargs)

        def append(frame):
            raise OSError(errno.ENOSPC, "No space left on device")

        writer.append_data = append
        return writer

    monkeypatch.setattr(imageio, "get_writer", full_disk)
    with pytest.raises(DcwmError, match="disk full"):
        write_mp4(tmp_path / "v.mp4", frames, 10)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["ok.mp4"]


@pytest.fixture
def small_disk(tmp_path):
    """A 2.5 MB tmpfs (needs the right to mount; skipped where there is none)."""
    import subprocess

    disk = tmp_path / "small"
    disk.mkdir()
    if subprocess.run(["mount", "-t", "tmpfs", "-o", "size=2500k", "tmpfs", str(disk)], capture_output=True).returncode:
        pytest.skip("cannot mount a small tmpfs here")
    yield disk
    subprocess.run(["umount", str(disk)], capture_output=True)


def test_a_disk_full_collect_with_images_leaves_every_format_readable(small_disk):
    """HDF5 + MCAP + LeRobot at once on a disk that fills up: one line, exit 2, and what was finished opens with
    plain h5py and mcap readers (no --recover), with nothing half-written or temporary left."""
    import h5py
    from mcap.reader import make_reader

    from dcwm_pipeline.data import open_dataset

    out = small_disk / "d"
    result = invoke(
        "collect",
        "--episodes",
        "20",
        "--cameras",
        "corner2",
        "--image-size",
        "64",
        "--format",
        "hdf5,mcap,lerobot",
        "--out",
        out,
    )
    assert result.returncode == 2 and "Traceback" not in result.stderr + result.stdout
    errors = [line for line in result.stderr.splitlines() if line.startswith("error:")]
    assert len(errors) == 1 and errors[0].startswith("error: disk full: no space left on device writing"), result.stderr
    assert not [p for p in out.iterdir() if "partial" in p.name]
    with h5py.File(out / "reach-v3_scripted.hdf5") as f:
        finished = int(f.attrs["total_episodes"])
        assert not f.attrs["complete"] and finished >= 1 and f["episode_0/images/corner2"].shape == (101, 64, 64, 3)
    with open(out / "reach-v3_scripted.mcap", "rb") as fh:
        assert sum(1 for _ in make_reader(fh).iter_messages(topics=["/action"])) == 100 * finished
    for path in out.iterdir():  # the LeRobot folder is there only when LeRobot could finish it
        with open_dataset(path) as reader:
            assert len(reader) == finished and reader.episode(0).images["corner2"].shape == (101, 64, 64, 3)
