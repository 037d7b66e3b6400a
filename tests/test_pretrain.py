"""`dcwm pretrain`: checkpoints, resume after SIGKILL, the agent API, and bad input."""

import csv
import dataclasses
import os
import signal
import subprocess
import time

import numpy as np
import pytest
from conftest import DCWM, assert_user_error, invoke, run

from dcwm_pipeline.agent import load_agent, load_checkpoint
from dcwm_pipeline.agent.checkpoint import read_checkpoint_info, save_checkpoint
from dcwm_pipeline.data import HDF5Writer
from dcwm_pipeline.data.hdf5_io import HDF5Reader
from dcwm_pipeline.training.offline import PretrainConfig, pretrain


def metrics_rows(run_dir):
    with open(run_dir / "metrics.csv", newline="") as fh:
        return list(csv.DictReader(fh))


@pytest.mark.slow
def test_pretrain_writes_run_folder_checkpoints_and_metrics(tmp_path, small_datasets):
    res = pretrain(
        PretrainConfig(
            datasets=(str(small_datasets["hdf5"]), str(small_datasets["mcap"])),
            preset="tiny",
            steps=30,
            out=str(tmp_path / "run"),
            checkpoint_every=10,
            log_every=10,
            eval_every=10,
        )
    )
    run_dir = res.run_dir
    assert sorted(p.name for p in (run_dir / "checkpoints").iterdir()) == ["10", "20", "30", "last"]
    assert (run_dir / "checkpoints" / "last").resolve().name == "30"
    assert (run_dir / "config.yaml").exists() and any((run_dir / "tensorboard").iterdir())
    rows = metrics_rows(run_dir)
    assert [int(r["step"]) for r in rows] == [10, 20, 30]
    for key in (
        "consistency_loss",
        "next_code_acc",
        "reward_loss",
        "q_mean",
        "codebook_usage",
        "updates_per_s",
        "heldout_next_code_acc",
    ):
        assert rows[-1][key] != "" and np.isfinite(float(rows[-1][key])), key
    info = read_checkpoint_info(run_dir)
    assert info.step == 30 and info.env_id == "mw/reach-v3" and info.config.preset == "tiny"
    assert [d["episodes"] for d in info.datasets] == [3, 3] and all(len(d["sha256"]) == 64 for d in info.datasets)
    assert not list((run_dir / "checkpoints").glob(".tmp-*"))


def test_save_then_load_gives_identical_actions(tmp_path, small_datasets):
    res = pretrain(
        PretrainConfig(datasets=(str(small_datasets["hdf5"]),), preset="tiny", steps=5, out=str(tmp_path / "r"))
    )
    agent, info = load_checkpoint(res.run_dir)
    save_checkpoint(tmp_path / "copy", info.step, agent, info.env_id, info.datasets)
    obs = HDF5Reader(small_datasets["hdf5"]).episode(0).observations[:5]
    for path in (res.run_dir, res.run_dir / "checkpoints" / "5", tmp_path / "copy"):
        a = load_agent(path, device="cpu")
        for mode in ("mppi", "policy"):
            for x in (a, agent):
                x.reset()
                x.generator.manual_seed(0)
            np.testing.assert_array_equal(a.act(obs, mode=mode), agent.act(obs, mode=mode))


@pytest.mark.slow
def test_resume_after_sigkill_continues_step_count_metrics_and_results(tmp_path, small_datasets):
    args = [
        "pretrain",
        "--dataset",
        str(small_datasets["hdf5"]),
        "--preset",
        "tiny",
        "--checkpoint-every",
        "10",
        "--log-every",
        "5",
        "--eval-every",
        "1000",
        "--seed",
        "3",
        "--prior-steps",
        "5",
    ]
    reference = run(*args, "--steps", "60", "--out", str(tmp_path / "ref"))
    assert reference.returncode == 0, reference.stderr
    proc = subprocess.Popen(
        [*DCWM, *args, "--steps", "100000", "--out", str(tmp_path / "killed")],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
    )
    last = tmp_path / "killed" / "checkpoints" / "last"
    deadline = time.time() + 120
    while time.time() < deadline and not (last.exists() and int(last.resolve().name) >= 20):
        assert proc.poll() is None, proc.stderr.read().decode()
        time.sleep(0.05)
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    killed_at = int(last.resolve().name)
    assert 20 <= killed_at < 60
    resumed = run(*args, "--steps", "60", "--out", str(tmp_path / "killed"), "--resume")
    assert resumed.returncode == 0, resumed.stderr
    rows = metrics_rows(tmp_path / "killed")
    assert [int(r["step"]) for r in rows] == list(range(5, 61, 5))  # no gap, no duplicate
    ref_rows = metrics_rows(tmp_path / "ref")
    for key in ("wm_loss", "critic_loss", "consistency_loss"):  # same results as the uninterrupted run
        assert [r[key] for r in rows] == [r[key] for r in ref_rows], key
    assert read_checkpoint_info(tmp_path / "killed").step == 60
    again = run(*args, "--steps", "30", "--out", str(tmp_path / "killed"), "--resume")  # fewer than it has done
    assert again.returncode == 0 and "has done its 60 updates already: nothing to train" in again.stdout, again.stderr
    assert "nan" not in again.stdout.lower() and metrics_rows(tmp_path / "killed") == rows
    assert read_checkpoint_info(tmp_path / "killed").step == 60


def _write(path, episodes, obs_dim=39, nan=False):
    from dcwm_pipeline.data.episode import DatasetMetadata, Episode

    md = DatasetMetadata(
        env_id="mw/reach-v3",
        suite="metaworld",
        task="reach-v3",
        obs_dim=obs_dim,
        act_dim=4,
        action_repeat=2,
        control_freq=40.0,
        max_episode_steps=10,
    )
    with HDF5Writer(path, md) as w:
        for _ in range(episodes):
            trunc = np.zeros(10, bool)
            trunc[-1] = True
            w.write(
                Episode(
                    np.zeros((11, obs_dim), np.float32),
                    np.zeros((10, 4), np.float32),
                    np.zeros(10, np.float32),
                    np.zeros(10, bool),
                    trunc,
                    np.zeros(10, bool),
                )
            )
    if nan:
        import h5py

        with h5py.File(path, "r+") as f:
            f["episode_0/observations"][3, 2] = np.nan
            del f["episode_0"].attrs["sha256"]  # as in a file from before the digests: the content check speaks
    return path


def test_bad_pretrain_input_is_one_line_and_exit_2(tmp_path, small_datasets):
    good = str(small_datasets["hdf5"])
    base = ["pretrain", "--preset", "tiny", "--steps", "2", "--prior-steps", "2"]
    other = _write(tmp_path / "other.hdf5", 2, obs_dim=12)
    empty = _write(tmp_path / "empty.hdf5", 0)
    nan = _write(tmp_path / "nan.hdf5", 2, nan=True)
    assert_user_error(
        invoke(*base, "--dataset", good, "--dataset", str(other), "--out", str(tmp_path / "a")),
        "(mw/reach-v3: obs 12, action 4) beside",
    )
    assert_user_error(invoke(*base, "--dataset", str(empty), "--out", str(tmp_path / "b")), "holds no episodes")
    assert_user_error(invoke(*base, "--dataset", str(nan), "--out", str(tmp_path / "c")), "non-finite")
    assert_user_error(
        invoke(*base, "--dataset", str(tmp_path / "nope.hdf5"), "--out", str(tmp_path / "d")), "dataset not found"
    )
    assert_user_error(
        invoke(*base, "--dataset", good, "--preset", "huge", "--out", str(tmp_path / "e")), "unknown preset"
    )
    assert invoke(*base, "--dataset", good, "--out", str(tmp_path / "f")).returncode == 0
    assert_user_error(invoke(*base, "--dataset", good, "--out", str(tmp_path / "f")), "pass --resume")
    assert_user_error(
        invoke(*base, "--dataset", good, "--out", str(tmp_path / "f"), "--resume", "--set", "latent_dim=16"),
        "trained with preset 'tiny' and other settings",
    )
    assert_user_error(invoke(*base, "--dataset", good, "--out", str(tmp_path / "g"), "--resume"), "nothing to resume")
    assert invoke(*base, "--dataset", good, "--out", str(tmp_path / "f"), "--overwrite").returncode == 0
    if not __import__("torch").cuda.is_available():
        assert_user_error(
            invoke(*base, "--dataset", good, "--out", str(tmp_path / "h"), "--device", "cuda"), "no CUDA device"
        )
    assert not any((tmp_path / k).exists() for k in "abcdegh")  # refused before a run folder is made


def test_corrupt_checkpoint_is_a_user_error(tmp_path, small_datasets):
    from dcwm_pipeline.errors import DcwmError

    res = pretrain(
        PretrainConfig(datasets=(str(small_datasets["hdf5"]),), preset="tiny", steps=2, out=str(tmp_path / "r"))
    )
    (res.run_dir / "checkpoints" / "2" / "model.safetensors").write_bytes(b"garbage")
    with pytest.raises(DcwmError, match="cannot load checkpoint"):
        load_agent(res.run_dir)
    with pytest.raises(DcwmError, match="checkpoint not found"):
        load_agent(tmp_path / "missing")


@pytest.mark.slow
def test_prior_epochs_train_only_the_prior_policy_after_the_model_and_run_once(tmp_path, small_datasets):
    """prior_epochs: policy-only updates after the model's; world model and critic unchanged by them; a finished
    run resumed does not repeat them; an obs prior policy saves and loads."""
    import torch

    ds = (str(small_datasets["hdf5"]),)
    kw = dict(datasets=ds, preset="tiny", steps=6, seed=3, overrides={"prior_input": "obs", "bc_alpha": 2.5})
    plain = pretrain(PretrainConfig(**kw, out=str(tmp_path / "plain")))
    more = pretrain(PretrainConfig(**kw, prior_epochs=40.0, out=str(tmp_path / "more")))
    a, b = load_agent(plain.run_dir), load_agent(more.run_dir)
    for name in ("encoder", "dynamics", "reward", "critic"):
        for p, q in zip(getattr(a.model, name).parameters(), getattr(b.model, name).parameters()):
            assert torch.equal(p, q), name
    assert not all(torch.equal(p, q) for p, q in zip(a.model.obs_actor.parameters(), b.model.obs_actor.parameters()))
    assert np.isfinite(more.metrics["obs_bc_loss"]) and read_checkpoint_info(more.run_dir).extra["prior_steps_done"]
    again = pretrain(PretrainConfig(**kw, prior_epochs=40.0, out=str(tmp_path / "more"), resume=True))
    c = load_agent(again.run_dir)
    assert all(torch.equal(p, q) for p, q in zip(b.model.obs_actor.parameters(), c.model.obs_actor.parameters()))


def test_prior_steps_scale_with_the_data_within_a_floor_and_the_cap():
    """Policy-only updates: prior_epochs passes over the data, at least prior_min_steps, at most max_steps; none unless
    asked; exactly prior_steps where given."""
    from dcwm_pipeline.training.offline import prior_steps

    cfg = PretrainConfig(datasets=("x",), prior_epochs=150.0, prior_min_steps=5000, max_steps=10_000)
    assert prior_steps(cfg, 3_600, 256) == 5000  # the quickstart's 36 reach episodes: the floor
    assert prior_steps(cfg, 12_000, 256) == 7031  # more data: more passes' worth
    assert prior_steps(cfg, 100_000, 256) == 10_000  # the cap
    assert prior_steps(PretrainConfig(datasets=("x",)), 100_000, 256) == 0
    assert prior_steps(dataclasses.replace(cfg, prior_steps=7), 100_000, 256) == 7  # --prior-steps: as asked
    assert prior_steps(dataclasses.replace(cfg, prior_steps=0), 3_600, 256) == 0
