"""--logger csv|tensorboard|wandb: a real W&B offline run is written and holds what metrics.csv holds."""

import csv
import hashlib
import json

import pytest
from conftest import assert_user_error, invoke


def _wandb_records(run_dir):
    """(history rows, run record) of the one offline W&B run under run_dir, read back with wandb's own reader."""
    from wandb.proto import wandb_internal_pb2 as pb
    from wandb.sdk.internal import datastore

    (file,) = run_dir.glob("wandb/offline-run-*/run-*.wandb")
    store = datastore.DataStore()
    store.open_for_scan(str(file))
    history, run = [], None
    while (raw := store.scan_record()) is not None:
        record = pb.Record()
        record.ParseFromString(raw[1])
        kind = record.WhichOneof("record_type")
        if kind == "history":
            history.append(
                {item.key or "/".join(item.nested_key): json.loads(item.value_json) for item in record.history.item}
            )
        elif kind == "run":
            run = record.run
    return history, run


def test_pretrain_logs_to_an_offline_wandb_run_by_default_when_not_logged_in(small_datasets, tmp_path, monkeypatch):
    monkeypatch.delenv("WANDB_API_KEY", raising=False)
    monkeypatch.delenv("WANDB_MODE", raising=False)
    monkeypatch.setenv("HOME", str(tmp_path))  # no ~/.netrc: not logged in
    out = tmp_path / "run"
    result = invoke(
        "pretrain",
        "--dataset",
        small_datasets["hdf5"],
        "--preset",
        "tiny",
        "--recipe",
        "paper",
        "--steps",
        "20",
        "--log-every",
        "5",
        "--logger",
        "csv,wandb",
        "--wandb",
        "group=smoke",
        "--wandb",
        "project=dcwm-tests",
        "--out",
        out,
    )
    assert result.returncode == 0, result.stderr
    assert not (out / "tensorboard").exists()  # not asked for
    history, run = _wandb_records(out)
    with open(out / "metrics.csv") as fh:
        rows = list(csv.DictReader(fh))
    assert [h["_step"] for h in history] == [int(r["step"]) for r in rows] == [5, 10, 15, 20]
    # csv: 6 digits
    assert [h["wm_loss"] for h in history] == pytest.approx([float(r["wm_loss"]) for r in rows], rel=1e-5)
    assert run.run_group == "smoke" and run.project == "dcwm-tests" and run.display_name == "run"
    config = {item.key or "/".join(item.nested_key): json.loads(item.value_json) for item in run.config.update}
    # the resolved config, as config.yaml
    assert config["agent"]["preset"] == "tiny" and config["command"] == "pretrain"


@pytest.mark.parametrize(
    "flags, fragment",
    [
        (("--logger", "csv,nope"), "unknown logger 'nope'"),
        (("--wandb", "project=x"), "it needs --logger wandb"),
        (("--logger", "wandb", "--wandb", "colour=red"), "--wandb colour: not a W&B setting"),
        (("--logger", "wandb", "--wandb", "project"), "give KEY=VALUE"),
    ],
)
def test_bad_logger_options_are_one_line(small_datasets, tmp_path, flags, fragment):
    for command in (
        ("pretrain", "--dataset", small_datasets["hdf5"]),
        ("finetune", "--from-scratch", "--task", "mw/reach-v3"),
    ):
        assert_user_error(invoke(*command, *flags, "--out", tmp_path / "x"), fragment)
        assert not (tmp_path / "x").exists()


def test_finetune_films_its_evaluations_and_logs_them_as_wandb_videos_at_their_env_step(
    pretrained, tmp_path, monkeypatch
):
    from dcwm_pipeline.data.video import read_frame_count

    monkeypatch.setenv("WANDB_MODE", "offline")
    out = tmp_path / "ft"
    result = invoke(
        "finetune",
        "--checkpoint",
        pretrained / "pre",
        "--steps",
        "200",
        "--eval-every",
        "200",
        "--eval-episodes",
        "2",
        "--eval-videos",
        "1",
        "--logger",
        "csv,wandb",
        "--out",
        out,
    )
    assert result.returncode == 0, result.stderr
    films = sorted(out.glob("videos/*/*.mp4"), key=lambda p: int(p.parent.name))
    # the first of 2
    assert [p.relative_to(out).as_posix() for p in films] == [
        "videos/0/episode_000_seed10000000.mp4",
        "videos/200/episode_000_seed10000000.mp4",
    ]
    assert all(read_frame_count(p) == 101 for p in films)  # 100 agent steps and the first frame
    history, _ = _wandb_records(out)
    logged = {h["_step"]: h["eval_video/videos"] for h in history if "eval_video/videos" in h}
    assert sorted(logged) == [0, 200] and all(len(v) == 1 and v[0]["_type"] == "video-file" for v in logged.values())
    (run_dir,) = out.glob("wandb/offline-run-*")
    for film in films:
        (video,) = logged[int(film.parent.name)]
        assert video["sha256"] == hashlib.sha256(film.read_bytes()).hexdigest()  # that evaluation's mp4, as it is
        assert (run_dir / "files" / video["path"]).read_bytes() == film.read_bytes()
    assert_user_error(
        invoke(
            "finetune",
            "--checkpoint",
            pretrained / "pre",
            "--eval-episodes",
            "2",
            "--eval-videos",
            "3",
            "--out",
            tmp_path / "x",
        ),
        "--eval-videos 3 must be between 0 and --eval-episodes 2",
    )
    assert not (tmp_path / "x").exists()
