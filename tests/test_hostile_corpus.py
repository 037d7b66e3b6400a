"""The hostile-input corpus (issue 14): every reader answers every malformed input with one line.

`hostile_corpus.build_corpus` writes 300+ malformed datasets, checkpoints and config values with h5py, mcap,
pyarrow and safetensors directly. Every reader runs on every case in-process (no exception but a one-line
DcwmError, no hang, nothing changed outside its output folder, nothing half-written left); the real CLI runs
on a sample, as a user meets it: exit 2 (or 1 for validate's verdict), one line on stderr, no traceback.
"""

from __future__ import annotations

import dataclasses

import pytest
from cli_helpers import run
from dcwm_pipeline.cli.app import app
from hostile_corpus import Case, build_corpus
from hostile_readers import run_case, snapshot
from typer.testing import CliRunner


@pytest.fixture(scope="module")
def corpus(tmp_path_factory):
    root = tmp_path_factory.mktemp("hostile")
    cases = build_corpus(root)
    return root, {case.name: case for case in cases}


def test_the_corpus_covers_every_reader_and_the_issues_examples(corpus):
    _, cases = corpus
    kinds = {case.kind for case in cases.values()}
    assert kinds == {"hdf5", "mcap", "lerobot", "path", "checkpoint", "agent_set", "flags"}
    assert len(cases) >= 300
    for name in ("hdf5/images_a_dataset", "hdf5/string_observations", "hdf5/scalar_actions", "hdf5/huge_declared_observations",
                 "hdf5/metadata_not_utf8", "hdf5/metadata_obs_dim_str_3", "mcap/no_action_topic", "mcap/no_state_topic",
                 "mcap/no_reward_topic", "mcap/ragged_observations", "lerobot/episodes_a_string",
                 "lerobot/camera_listed_absent", "lerobot/parquet_other_columns", "path/fifo_named_hdf5",
                 "checkpoint/config_python_tag", "checkpoint/config_invalid_yaml", "checkpoint/agent_latent_dim_10000000",
                 "checkpoint/weights_nan", "checkpoint/replay_garbage", "checkpoint/state_no_numpy_rng"):
        assert name in cases, name


def test_the_unharmed_bases_read_cleanly(corpus):
    root, cases = corpus
    for name in ("hdf5/base", "mcap/base", "mcap/handmade_good", "lerobot/base", "checkpoint/base"):
        assert run_case(cases[name], root) == [], name


@pytest.mark.parametrize("kind", ["hdf5", "mcap", "lerobot", "path", "checkpoint", "agent_set", "flags"])
def test_every_reader_answers_every_hostile_input_in_one_line(corpus, kind):
    root, cases = corpus
    failures = [f for case in cases.values() if case.kind == kind for f in run_case(case, root)]
    assert not failures, "\n".join(f"{f.case} [{f.reader}]: {f.what}" for f in failures)


# ------------------------------------------------------------------------------- the CLI, on a sample

def assert_one_line(code, stderr, stdout="", codes=(2,)):
    """Exit 2: exactly one `error:` line. Exit 1 (validate's verdict): only `warning:`/`invalid:` lines."""
    assert code in codes, f"exit {code}: {stdout}{stderr}"
    assert "Traceback" not in stderr and "Traceback" not in stdout
    lines = [line for line in stderr.splitlines() if line.strip()]
    if code == 1:
        assert lines and all(line.startswith(("warning:", "invalid:", "…")) for line in lines), stderr
        assert any(line.startswith("invalid:") for line in lines), stderr
    else:
        assert len(lines) == 1 and lines[0].startswith("error:"), stderr


DATASET_SAMPLE = ["hdf5/images_a_dataset", "hdf5/string_observations", "hdf5/scalar_actions", "hdf5/huge_declared_observations",
                  "hdf5/metadata_not_utf8", "hdf5/metadata_cameras_int_5", "mcap/no_action_topic", "mcap/ragged_observations",
                  "mcap/metadata_act_dim_2", "lerobot/episodes_a_string", "lerobot/parquet_other_columns",
                  "lerobot/camera_listed_absent"]


@pytest.mark.parametrize("name", DATASET_SAMPLE)
def test_cli_datasets_commands_refuse_a_hostile_file_in_one_line(corpus, name, tmp_path):
    root, cases = corpus
    path = cases[name].path
    before = snapshot(root, root / "out")
    runner = CliRunner()
    verdict = runner.invoke(app, ["datasets", "validate", str(path)])
    assert_one_line(verdict.exit_code, verdict.stderr, verdict.stdout, codes=(1, 2))
    for args in (["inspect", path], ["stats", path, "--out", tmp_path / "stats"],
                 ["convert", path, "--to", "hdf5", "--out", tmp_path / "c.hdf5"]):
        result = runner.invoke(app, ["datasets", *map(str, args)])
        if args[0] == "inspect" and verdict.exit_code == 1 and result.exit_code == 0:
            continue  # a readable file whose episodes have problems: inspect summarises it, validate lists them
        assert_one_line(result.exit_code, result.stderr, result.stdout)
    assert not (tmp_path / "c.hdf5").exists() and not list(tmp_path.glob("*partial*"))
    assert snapshot(root, root / "out") == before


def test_cli_subprocess_sample_exit_codes_and_no_hang(corpus, tmp_path):
    """The real entry point (`main()` and its guard), as a user runs it; a FIFO must not block it."""
    root, cases = corpus
    checks = [
        (["datasets", "inspect", cases["path/fifo_named_hdf5"].path], (2,), "FIFO"),
        (["datasets", "convert", cases["path/fifo_named_mcap"].path, "--to", "hdf5", "--out", tmp_path / "f.hdf5"], (2,), "FIFO"),
        (["datasets", "validate", cases["hdf5/nan_observation_undigested"].path], (1,), "non-finite"),
        (["datasets", "validate", cases["mcap/no_reward_topic"].path], (1,), "rewards"),
        (["finetune", "--checkpoint", cases["checkpoint/config_python_tag"].path, "--out", tmp_path / "ft"], (2,), "not valid YAML"),
        (["finetune", "--checkpoint", cases["checkpoint/agent_latent_dim_10000000"].path, "--out", tmp_path / "ft"], (2,), "latent_dim"),
        (["collect", "--seed", "-1", "--out", tmp_path], (2,), "--seed must be in [0, 4294967295]"),
        (["pretrain", "--dataset", cases["hdf5/base"].path, "--set", "gamma=[", "--out", tmp_path / "p"], (2,), "plain YAML value"),
    ]
    for args, codes, fragment in checks:
        result = run(*args, timeout=60)
        assert_one_line(result.returncode, result.stderr, result.stdout, codes)
        assert fragment in result.stderr, result.stderr
    assert not (tmp_path / "f.hdf5").exists() and not (tmp_path / "ft").exists()


BAD_FLAGS = [
    (["collect", "--noise", "nan"], "--noise must be a finite number"),
    (["collect", "--seed", str(2**64)], "--seed must be in"),
    (["collect", "--episodes", "1", "--image-size", "100000"], "--image-size must be in [16, 1024]"),
    (["collect", "--episodes", "3", "--seed", str(2**32 - 2)], "passes the last seed"),
    (["pretrain", "--checkpoint-every", "0"], "--checkpoint-every must be ≥ 1"),
    (["pretrain", "--set", "latent_dim=1000000000000"], "latent_dim (--set latent_dim=…) must be in [1, 16384]"),
    (["pretrain", "--set", "fsq_levels=5"], "expects a list"),
    (["pretrain", "--set", "lr_wm=-1"], "lr_wm (--set lr_wm=…) must be in (0, 1]"),
    (["pretrain", "--set", "latent_dim=!!python/object/apply:os.system [ls]"], "plain YAML value"),
    (["finetune", "--from-scratch", "--task", "mw/reach-v3", "--updates-per-step", "0"], "--updates-per-step must be in [1, 1000]"),
    (["finetune", "--from-scratch", "--task", "mw/reach-v3", "--eval-episodes", "0"], "--eval-episodes must be in"),
    (["evaluate", "--policy", "scripted", "--task", "mw/reach-v3", "--video-size", "100000"], "--video-size must be in [16, 1024]"),
    (["evaluate", "--policy", "scripted", "--task", "mw/reach-v3", "--seed", "-5"], "--seed must be in"),
]


@pytest.mark.parametrize("args, fragment", BAD_FLAGS)
def test_cli_numeric_values_have_ranges(corpus, tmp_path, args, fragment):
    root, cases = corpus
    extra = ["--dataset", str(cases["hdf5/base"].path)] if args[0] == "pretrain" else []
    result = CliRunner().invoke(app, [*args, *extra, "--out", str(tmp_path / "o")])
    assert_one_line(result.exit_code, result.stderr, result.stdout)
    assert fragment in result.stderr, result.stderr
    assert not (tmp_path / "o").exists()


def test_an_existing_file_as_an_output_folder_is_refused(corpus, tmp_path):
    root, cases = corpus
    blocker = tmp_path / "file"
    blocker.write_text("x")
    for args in (["collect", "--episodes", "1"], ["pretrain", "--dataset", str(cases["hdf5/base"].path)],
                 ["evaluate", "--policy", "scripted", "--task", "mw/reach-v3"],
                 ["datasets", "stats", str(cases["hdf5/base"].path)]):
        result = CliRunner().invoke(app, [*args, "--out", str(blocker)])
        assert_one_line(result.exit_code, result.stderr, result.stdout)
        assert "is a file, not a folder" in result.stderr
    assert blocker.read_text() == "x"


def test_a_weight_that_is_nan_is_refused_on_load(corpus):
    from dcwm_pipeline.errors import DcwmError
    from dcwm_pipeline.training.checkpoint import load_agent, load_checkpoint

    _, cases = corpus
    for name in ("checkpoint/weights_nan", "checkpoint/weights_inf"):
        with pytest.raises(DcwmError, match="NaN or infinite"):
            load_agent(cases[name].path, device="cpu")
    with pytest.raises(DcwmError, match="NaN or infinite"):
        load_checkpoint(cases["checkpoint/optim_nan"].path, device="cpu")


def test_case_names_are_unique_and_paths_stay_in_the_corpus(corpus):
    root, cases = corpus
    paths = [c.path for c in cases.values() if c.path is not None and c.kind != "path"]
    assert all(root in p.parents for p in paths)
    assert len({dataclasses.astuple(c)[0] for c in cases.values()}) == len(cases)
    assert isinstance(next(iter(cases.values())), Case)
