"""Two processes, one folder: a run folder, a sweep folder or a dataset's files is claimed before anything is written;
a second process is refused in one line naming the first, and a claim left by a killed process is free at once.
Every test here uses real processes: the claim is a kernel lock, and only another process can contend for it."""

import json
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest
from conftest import DCWM, assert_user_error, invoke

from dcwm_pipeline import claims
from dcwm_pipeline.data import open_dataset

HOLD = """
import sys, time
from pathlib import Path
from dcwm_pipeline import claims
with claims.claim(Path(sys.argv[1]), sys.argv[2]):
    print("held", flush=True)
    release = Path(sys.argv[3])
    while not release.exists():
        time.sleep(0.02)
"""


def hold(lock: Path, command: str, release: Path) -> subprocess.Popen:
    """Another process holding the claim `lock` until `release` exists."""
    proc = subprocess.Popen(
        [sys.executable, "-c", HOLD, str(lock), command, str(release)], stdout=subprocess.PIPE, text=True
    )
    assert proc.stdout.readline() == "held\n"
    return proc


def listing(folder: Path) -> dict[str, float]:
    return {str(p.relative_to(folder)): p.stat().st_mtime for p in sorted(folder.rglob("*"))} if folder.exists() else {}


def test_a_held_claim_is_refused_naming_its_holder_and_is_free_the_moment_it_is_killed(tmp_path):
    lock = claims.folder_claim(tmp_path / "run")
    proc = hold(lock, "finetune", tmp_path / "never")
    try:
        with pytest.raises(claims.ClaimedError) as refused:
            with claims.claim(lock, "pretrain"):
                pass
        assert str(refused.value).startswith(
            f"{tmp_path / 'run'} is in use by dcwm finetune (pid {proc.pid} on {socket.gethostname()}, since "
        )
        assert json.loads(lock.read_text())["pid"] == proc.pid  # the refused one wrote nothing
    finally:
        proc.kill()  # SIGKILL: no clean-up of its own
        proc.wait()
    assert lock.exists()  # what a killed holder leaves: its file, no longer locked
    with claims.claim(lock, "pretrain"):  # taken over at once, no timeout
        assert json.loads(lock.read_text())["pid"] == os.getpid()
        with claims.claim(lock, "pretrain"):  # the same process again: nested, not refused
            pass
        assert lock.exists()
    assert not lock.exists()  # released: nothing left behind


def test_a_waiting_claim_gets_the_lock_when_its_holder_ends(tmp_path):
    lock = claims.file_claim(tmp_path / "cache" / "main")
    release = tmp_path / "release"
    proc = hold(lock, "agents pull", release)
    t0 = time.perf_counter()
    subprocess.Popen(
        [sys.executable, "-c", f"import time, pathlib; time.sleep(1); pathlib.Path({str(release)!r}).touch()"]
    )
    with claims.claim(lock, "agents pull", wait=True):
        assert time.perf_counter() - t0 >= 0.9 and proc.wait(5) == 0
        assert json.loads(lock.read_text())["pid"] == os.getpid()


def test_every_command_refuses_an_output_another_process_holds_and_writes_nothing(tmp_path, small_datasets):
    held = tmp_path / "held"
    release = tmp_path / "release"
    procs = [
        hold(claims.folder_claim(held / name), name, release) for name in ("pretrain", "finetune", "evaluate", "sweep")
    ]
    procs.append(hold(claims.file_claim(held / "data" / "mine"), "collect", release))
    before = listing(held)
    try:
        pid = procs[0].pid
        assert_user_error(
            invoke(
                "pretrain",
                "--dataset",
                small_datasets["hdf5"],
                "--preset",
                "tiny",
                "--steps",
                5,
                "--out",
                held / "pretrain",
            ),
            f"{held / 'pretrain'} is in use by dcwm pretrain (pid {pid} on ",
        )
        assert_user_error(
            invoke(
                "pretrain",
                "--dataset",
                small_datasets["hdf5"],
                "--preset",
                "tiny",
                "--steps",
                5,
                "--overwrite",
                "--out",
                held / "pretrain",
            ),
            "is in use by dcwm pretrain",
        )
        assert_user_error(
            invoke(
                "finetune",
                "--from-scratch",
                "--task",
                "mw/reach-v3",
                "--steps",
                100,
                "--preset",
                "tiny",
                "--out",
                held / "finetune",
            ),
            f"{held / 'finetune'} is in use by dcwm finetune",
        )
        assert_user_error(
            invoke(
                "evaluate", "--policy", "random", "--task", "mw/reach-v3", "--episodes", 1, "--out", held / "evaluate"
            ),
            f"{held / 'evaluate'} is in use by dcwm evaluate",
        )
        assert_user_error(
            invoke("collect", "--task", "mw/reach-v3", "--episodes", 1, "--name", "mine", "--out", held / "data"),
            f"{held / 'data' / 'mine'}.hdf5 is in use by dcwm collect",
        )
        assert_user_error(
            invoke(
                "sweep",
                "--tasks",
                "mw/reach-v3",
                "--stages",
                "collect",
                "--set",
                "collect.episodes=1",
                "--out",
                held / "sweep",
            ),
            f"{held / 'sweep'} is in use by dcwm sweep",
        )
        assert listing(held) == before  # nothing written, not even a log
        other = invoke("collect", "--task", "mw/reach-v3", "--episodes", 1, "--name", "theirs", "--out", held / "data")
        assert other.returncode == 0, other.stderr  # another name in the same folder is another claim
    finally:
        release.touch()
        for proc in procs:
            proc.wait(10)


def _pretrain(out: Path, dataset: Path) -> subprocess.Popen:
    return subprocess.Popen(
        [
            *DCWM,
            "pretrain",
            "--dataset",
            str(dataset),
            "--preset",
            "tiny",
            "--steps",
            "40",
            "--prior-steps",
            "5",
            "--out",
            str(out),
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env={**os.environ, "OMP_NUM_THREADS": "1", "COLUMNS": "200"},
    )


def test_two_pretrains_started_at_once_on_one_folder_one_trains_and_the_other_writes_nothing(tmp_path, small_datasets):
    out = tmp_path / "run"
    first, second = _pretrain(out, small_datasets["hdf5"]), _pretrain(out, small_datasets["hdf5"])
    results = [(p.wait(300), *p.communicate()) for p in (first, second)]
    codes = sorted(code for code, _, _ in results)
    assert codes == [0, 2], results
    refused = next(err for code, _, err in results if code == 2).strip().splitlines()
    assert len(refused) == 1 and ("is in use by dcwm pretrain" in refused[0] or "already exists" in refused[0]), refused
    assert len(list(out.glob("events.out.tfevents.*"))) <= 1 and not (out / ".dcwm-claim").exists()
    rows = (out / "metrics.csv").read_text().splitlines()
    assert len({len(r.split(",")) for r in rows}) == 1  # one writer: no stray line
    assert json.loads((out / "checkpoints" / "last" / "state.json").read_text())["step"] == 40


def _sweep(out: Path, *extra: str) -> subprocess.Popen:
    return subprocess.Popen(
        [
            *DCWM,
            "sweep",
            "--tasks",
            "mw/reach-v3",
            "--seeds",
            "0,1",
            "--stages",
            "collect,pretrain",
            "--set",
            "collect.episodes=2",
            "--set",
            "pretrain.steps=40",
            "--set",
            "pretrain.prior_steps=5",
            "--preset",
            "tiny",
            "--workers",
            "1",
            "--out",
            str(out),
            *extra,
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        start_new_session=True,
        env={**os.environ, "OMP_NUM_THREADS": "1", "COLUMNS": "200"},
    )


def _ran(stdout: str) -> int:
    """How many jobs a sweep's closing line says it ran."""
    line = next(x for x in stdout.splitlines() if " jobs in " in x)
    return int(line.split(": ")[1].split(" run")[0])


def _end(proc: subprocess.Popen) -> None:
    """Kill what is left of a sweep's process group (a killed driver's Ray)."""
    try:
        os.killpg(proc.pid, signal.SIGKILL)
    except ProcessLookupError:
        pass


@pytest.mark.slow
def test_two_sweeps_on_one_folder_never_run_a_job_twice_and_a_killed_driver_is_taken_over(tmp_path):
    out = tmp_path / "sweep"
    a, b = _sweep(out), _sweep(out)
    try:
        results = [(p.wait(300), *p.communicate()) for p in (a, b)]
    finally:
        _end(a), _end(b)
    assert sorted(code for code, _, _ in results) == [0, 2], results
    refused = next(err for code, _, err in results if code == 2).strip().splitlines()
    assert refused == [
        f"error: {out} is in use by dcwm sweep (pid {a.pid if results[1][0] == 2 else b.pid} on "
        f"{socket.gethostname()}, since {refused[0].split('since ')[1]}"
    ], refused
    assert _ran(next(o for code, o, _ in results if code == 0)) == 4
    for seed in (0, 1):
        path = out / "mw/reach-v3" / str(seed) / "collect" / "reach-v3_scripted.hdf5"
        assert invoke("datasets", "validate", path).returncode == 0
        with open_dataset(path) as ds:
            assert len(ds) == 2

    # A driver killed mid-run (SIGKILL, its Ray left behind): the command again takes its claim over and finishes
    # without redoing a job that had finished.
    out = tmp_path / "killed"
    driver = _sweep(out)
    try:
        deadline = time.time() + 240
        while time.time() < deadline and not list(out.glob("mw/reach-v3/*/collect/done")):
            assert driver.poll() is None, driver.communicate()
            time.sleep(0.1)
        os.kill(driver.pid, signal.SIGKILL)
        driver.wait()
        done_before = {p: p.read_text() for p in out.glob("mw/reach-v3/*/*/done")}
        assert done_before and (out / ".dcwm-claim").exists()  # what a killed driver leaves: an unlocked claim
        again = _sweep(out)
        try:
            code, stdout, stderr = again.wait(300), *again.communicate()
        finally:
            _end(again)
    finally:
        _end(driver)
    assert code == 0, stdout + stderr
    assert _ran(stdout) <= 4 - len(done_before)  # (a job its orphaned Ray finished meanwhile counts as run here)
    assert all(p.read_text() == text for p, text in done_before.items())  # not redone
    assert len(list(out.glob("mw/reach-v3/*/*/done"))) == 4 and not (out / ".dcwm-claim").exists()
