"""A collector killed with SIGKILL mid-run leaves every finished episode readable and validate-clean.

The collector is a real `dcwm` process: a kill is what the test is about. The validate that follows runs in process."""

import os
import signal
import subprocess
import time

import numpy as np
import pytest
from conftest import DCWM, invoke

from dcwm_pipeline.data import open_dataset
from dcwm_pipeline.data.summary import validate
from dcwm_pipeline.envs import make_env
from dcwm_pipeline.errors import DcwmError
from dcwm_pipeline.policies import make_policy
from dcwm_pipeline.rollout import rollout


def _finished_episodes(path) -> int:
    try:
        with open_dataset(path) as reader:
            return len(reader)
    except DcwmError:
        return 0


@pytest.mark.slow
def test_sigkill_mid_collect_keeps_finished_episodes(tmp_path):
    cmd = [
        *DCWM,
        "collect",
        "--task",
        "mw/reach-v3",
        "--episodes",
        "500",
        "--noise",
        "0.2",
        "--format",
        "hdf5,mcap",
        "--out",
        str(tmp_path),
        "--name",
        "killed",
    ]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    mcap = tmp_path / "killed.mcap"
    deadline = time.time() + 120
    while time.time() < deadline and (not mcap.exists() or _finished_episodes(mcap) < 4):
        assert proc.poll() is None, proc.stderr.read().decode()
        time.sleep(0.2)
    time.sleep(0.13)  # land somewhere inside a later episode
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()

    env = make_env("mw/reach-v3")
    policy = make_policy("scripted", env.spec, noise=0.2)
    counts = {}
    for ext in ("hdf5", "mcap"):
        with open_dataset(tmp_path / f"killed.{ext}") as reader:
            assert not reader.complete
            report = validate(reader)
            assert report.ok, report.problems
            counts[ext] = len(reader)
            for i in range(len(reader)):  # each one is exactly what the collector produced for its seed
                expected = rollout(env, policy, seed=i)
                np.testing.assert_array_equal(reader.episode(i).actions, expected.actions)
        cli = invoke("datasets", "validate", tmp_path / f"killed.{ext}")
        assert cli.returncode == 0 and "did not finish" in cli.stderr, cli.stdout + cli.stderr
    assert counts["mcap"] >= 4 and counts["hdf5"] >= counts["mcap"]  # HDF5 is written first
