"""--logger csv|tensorboard|wandb: a real W&B offline run is written and holds what metrics.csv holds."""

import csv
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
            history.append({item.key or "/".join(item.nested_key): json.loads(item.value_json) for item in record.history.item})
        elif kind == "run":
            run = record.run
    return history, run


def test_pretrain_logs_to_an_offline_wandb_run_by_default_when_not_logged_in(small_datasets, tmp_path, monkeypatch):
    monkeypatch.delenv("WANDB_API_KEY", raising=False)
    monkeypatch.delenv("WANDB_MODE", raising=False)
    monkeypatch.setenv("HOME", str(tmp_path))  # no ~/.netrc: not logged in
    out = tmp_path / "run"
    result = invoke("pretrain", "--dataset", small_datasets["hdf5"], "--preset", "tiny", "--recipe", "paper", "--steps", "20", "--log-every", "5",
                    "--logger", "csv,wandb", "--wandb", "group=smoke", "--wandb", "project=dcwm-tests", "--out", out)
    assert result.returncode == 0, result.stderr
    assert not (out / "tensorboard").exists()  # not asked for
    history, run = _wandb_records(out)
    with open(out / "metrics.csv") as fh:
        rows = list(csv.DictReader(fh))
    assert [h["_step"] for h in history] == [int(r["step"]) for r in rows] == [5, 10, 15, 20]
    assert [h["wm_loss"] for h in history] == pytest.approx([float(r["wm_loss"]) for r in rows], rel=1e-5)  # csv: 6 digits
    assert run.run_group == "smoke" and run.project == "dcwm-tests" and run.display_name == "run"
    config = {item.key or "/".join(item.nested_key): json.loads(item.value_json) for item in run.config.update}
    assert config["agent"]["preset"] == "tiny" and config["command"] == "pretrain"  # the resolved config, as config.yaml


@pytest.mark.parametrize("flags, fragment", [
    (("--logger", "csv,nope"), "unknown logger 'nope'"),
    (("--wandb", "project=x"), "it needs --logger wandb"),
    (("--logger", "wandb", "--wandb", "colour=red"), "--wandb colour: not a W&B setting"),
    (("--logger", "wandb", "--wandb", "project"), "give KEY=VALUE"),
])
def test_bad_logger_options_are_one_line(small_datasets, tmp_path, flags, fragment):
    for command in (("pretrain", "--dataset", small_datasets["hdf5"]), ("finetune", "--from-scratch", "--task", "mw/reach-v3")):
        assert_user_error(invoke(*command, *flags, "--out", tmp_path / "x"), fragment)
        assert not (tmp_path / "x").exists()
