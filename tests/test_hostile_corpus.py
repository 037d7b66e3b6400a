"""The hostile-input corpus (issue 14): every reader answers every malformed input with one line.

`hostile_corpus.build_corpus` writes 300+ malformed datasets, checkpoints and config values with h5py, mcap,
pyarrow and safetensors directly. Every reader runs on every case in-process (no exception but a one-line
DcwmError, no hang, nothing changed outside its output folder, nothing half-written left); the real CLI runs
on a sample, as a user meets it: exit 2 (or 1 for validate's verdict), one line on stderr, no traceback.
"""

from __future__ import annotations

import pytest
from conftest import invoke, run
from hostile_corpus import build_corpus
from hostile_readers import run_case, snapshot


@pytest.fixture(scope="module")
def built(tmp_path_factory):
    """The corpus as `build_corpus` returns it: a list, so a name given twice still shows."""
    root = tmp_path_factory.mktemp("hostile")
    return root, build_corpus(root)


@pytest.fixture(scope="module")
def corpus(built):
    root, cases = built
    return root, {case.name: case for case in cases}


def test_the_corpus_covers_every_reader_and_the_issues_examples(corpus):
    _, cases = corpus
    kinds = {case.kind for case in cases.values()}
    assert kinds == {"hdf5", "mcap", "lerobot", "path", "checkpoint", "agent_set", "flags"}
    assert len(cases) >= 300
    for name in (
        "hdf5/images_a_dataset",
        "hdf5/episodes_past_max_episode_steps",
        "hdf5/images_larger_than_metadata",
        "mcap/decompression_bomb",
        "mcap/frames_other_size",
        "mcap/wrong_obs_dim",
        "lerobot/decompression_bomb",
        "hdf5/string_observations",
        "hdf5/scalar_actions",
        "hdf5/huge_declared_observations",
        "hdf5/metadata_not_utf8",
        "hdf5/metadata_obs_dim_str_3",
        "mcap/no_action_topic",
        "mcap/no_state_topic",
        "mcap/no_reward_topic",
        "mcap/ragged_observations",
        "lerobot/episodes_a_string",
        "lerobot/camera_listed_absent",
        "lerobot/parquet_other_columns",
        "path/fifo_named_hdf5",
        "checkpoint/config_python_tag",
        "checkpoint/config_invalid_yaml",
        "checkpoint/agent_latent_dim_10000000",
        "checkpoint/weights_nan",
        "checkpoint/replay_garbage",
        "checkpoint/state_no_numpy_rng",
    ):
        assert name in cases, name


def test_the_unharmed_bases_read_cleanly(corpus):
    root, cases = corpus
    for name in (
        "hdf5/base",
        "mcap/base",
        "mcap/handmade_good",
        "lerobot/base",
        "lerobot/base_with_camera",
        "checkpoint/base",
    ):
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


DATASET_SAMPLE = [
    "hdf5/images_a_dataset",
    "hdf5/string_observations",
    "hdf5/scalar_actions",
    "hdf5/huge_declared_observations",
    "hdf5/metadata_not_utf8",
    "hdf5/metadata_cameras_int_5",
    "mcap/no_action_topic",
    "mcap/ragged_observations",
    "mcap/metadata_act_dim_2",
    "lerobot/episodes_a_string",
    "lerobot/parquet_other_columns",
    "lerobot/camera_listed_absent",
]


@pytest.mark.parametrize("name", DATASET_SAMPLE)
def test_cli_datasets_commands_refuse_a_hostile_file_in_one_line(corpus, name, tmp_path):
    root, cases = corpus
    path = cases[name].path
    before = snapshot(root, root / "out")
    verdict = invoke("datasets", "validate", str(path))
    assert_one_line(verdict.returncode, verdict.stderr, verdict.stdout, codes=(1, 2))
    for args in (
        ["inspect", path],
        ["stats", path, "--out", tmp_path / "stats"],
        ["convert", path, "--to", "hdf5", "--out", tmp_path / "c.hdf5"],
    ):
        result = invoke("datasets", *map(str, args))
        if args[0] == "inspect" and verdict.returncode == 1 and result.returncode == 1:
            # a readable file whose episodes have problems: inspect summarises it and says, in one line, it is invalid
            assert_one_line(result.returncode, result.stderr, result.stdout, codes=(1,))
            assert len(result.stderr.strip().splitlines()) == 1, result.stderr
            continue
        assert_one_line(result.returncode, result.stderr, result.stdout)
    assert not (tmp_path / "c.hdf5").exists() and not list(tmp_path.glob("*partial*"))
    assert snapshot(root, root / "out") == before


def test_cli_subprocess_sample_exit_codes_and_no_hang(corpus, tmp_path):
    """The real entry point (`main()` and its guard), as a user runs it; a FIFO must not block it."""
    root, cases = corpus
    checks = [
        (["datasets", "inspect", cases["path/fifo_named_hdf5"].path], (2,), "FIFO"),
        (
            ["datasets", "convert", cases["path/fifo_named_mcap"].path, "--to", "hdf5", "--out", tmp_path / "f.hdf5"],
            (2,),
            "FIFO",
        ),
        (["datasets", "validate", cases["hdf5/nan_observation_undigested"].path], (1,), "non-finite"),
        (["datasets", "validate", cases["mcap/no_reward_topic"].path], (1,), "rewards"),
        (
            ["finetune", "--checkpoint", cases["checkpoint/config_python_tag"].path, "--out", tmp_path / "ft"],
            (2,),
            "not valid YAML",
        ),
        (
            ["finetune", "--checkpoint", cases["checkpoint/agent_latent_dim_10000000"].path, "--out", tmp_path / "ft"],
            (2,),
            "latent_dim",
        ),
        (["collect", "--seed", "-1", "--out", tmp_path], (2,), "--seed must be in [0, 4294967295]"),
        (
            ["pretrain", "--dataset", cases["hdf5/base"].path, "--set", "gamma=[", "--out", tmp_path / "p"],
            (2,),
            "plain YAML value",
        ),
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
    (
        ["finetune", "--from-scratch", "--task", "mw/reach-v3", "--updates-per-step", "0"],
        "--updates-per-step must be in [1, 1000]",
    ),
    (["finetune", "--from-scratch", "--task", "mw/reach-v3", "--eval-episodes", "0"], "--eval-episodes must be in"),
    (
        ["evaluate", "--policy", "scripted", "--task", "mw/reach-v3", "--video-size", "100000"],
        "--video-size must be in [16, 1024]",
    ),
    (["evaluate", "--policy", "scripted", "--task", "mw/reach-v3", "--seed", "-5"], "--seed must be in"),
]


@pytest.mark.parametrize("args, fragment", BAD_FLAGS)
def test_cli_numeric_values_have_ranges(corpus, tmp_path, args, fragment):
    root, cases = corpus
    extra = ["--dataset", str(cases["hdf5/base"].path)] if args[0] == "pretrain" else []
    result = invoke(*args, *extra, "--out", str(tmp_path / "o"))
    assert_one_line(result.returncode, result.stderr, result.stdout)
    assert fragment in result.stderr, result.stderr
    assert not (tmp_path / "o").exists()


def test_an_existing_file_as_an_output_folder_is_refused(corpus, tmp_path):
    root, cases = corpus
    blocker = tmp_path / "file"
    blocker.write_text("x")
    for args in (
        ["collect", "--episodes", "1"],
        ["pretrain", "--dataset", str(cases["hdf5/base"].path)],
        ["evaluate", "--policy", "scripted", "--task", "mw/reach-v3"],
        ["datasets", "stats", str(cases["hdf5/base"].path)],
    ):
        result = invoke(*args, "--out", str(blocker))
        assert_one_line(result.returncode, result.stderr, result.stdout)
        assert "is a file, not a folder" in result.stderr
    assert blocker.read_text() == "x"


def test_a_weight_that_is_nan_is_refused_on_load(corpus):
    from dcwm_pipeline.agent import load_agent, load_checkpoint
    from dcwm_pipeline.errors import DcwmError

    _, cases = corpus
    for name in ("checkpoint/weights_nan", "checkpoint/weights_inf"):
        with pytest.raises(DcwmError, match="NaN or infinite"):
            load_agent(cases[name].path, device="cpu")
    with pytest.raises(DcwmError, match="NaN or infinite"):
        load_checkpoint(cases["checkpoint/optim_nan"].path, device="cpu")


def test_case_names_are_unique_and_paths_stay_in_the_corpus(built):
    root, cases = built  # the list: names counted in the dict keyed by name could never repeat
    paths = [c.path for c in cases if c.path is not None and c.kind != "path"]
    assert paths and all(root in p.parents for p in paths)
    names = [c.name for c in cases]
    assert len(set(names)) == len(names), sorted(n for n in set(names) if names.count(n) > 1)
    assert all(name.startswith(f"{c.kind}/") for name, c in zip(names, cases))  # the kind names its reader


# ------------------------------------------------------------------------------- checked before acted on


@pytest.fixture
def decoded(monkeypatch):
    """The sizes of the images PIL decodes, one entry per `ImageFile.load` call: every PNG or JPEG decoding, dcwm's
    or `datasets`', goes through it (opening an image reads only its header)."""
    from PIL import ImageFile

    calls: list[tuple[int, int]] = []
    load = ImageFile.ImageFile.load

    def counting_load(self):
        calls.append(self.size)
        return load(self)

    monkeypatch.setattr(ImageFile.ImageFile, "load", counting_load)
    return calls


def test_image_headers_give_the_size_that_decoding_would(decoded):
    import io

    from PIL import Image

    from dcwm_pipeline.data.schema import encoded_image_size
    from dcwm_pipeline.errors import DcwmError

    for h, w in ((1, 1), (8, 13), (480, 640), (64, 3000)):
        for mode, fmt, options in (
            ("RGB", "PNG", {}),
            ("L", "PNG", {}),
            ("RGBA", "PNG", {}),
            ("RGB", "JPEG", {}),
            ("RGB", "JPEG", {"progressive": True}),
            ("L", "JPEG", {}),
        ):
            buf = io.BytesIO()
            Image.new(mode, (w, h), 9).save(buf, format=fmt, **options)
            assert encoded_image_size(buf.getvalue(), "frame") == (h, w), (mode, fmt, options)
    assert decoded == []
    for data, fragment in (
        (b"GIF89a" + bytes(20), "neither PNG nor JPEG"),
        (b"\x89PNG\r\n\x1a\n" + bytes(4), "IHDR"),
        (b"\xff\xd8\xff\xda\x00\x08" + bytes(20), "SOF"),
        (b"", "neither PNG nor JPEG"),
    ):
        with pytest.raises(DcwmError, match=fragment):
            encoded_image_size(data, "frame")


@pytest.mark.parametrize(
    "name, size",
    [
        ("mcap/decompression_bomb", "3000×3000"),
        ("lerobot/decompression_bomb", "3000×3000"),
        ("mcap/frames_other_size", "16×16"),
    ],
)
def test_frames_larger_than_the_metadata_are_refused_before_a_pixel_is_decoded(corpus, decoded, tmp_path, name, size):
    from dcwm_pipeline.data import open_dataset
    from dcwm_pipeline.data.convert import convert_dataset
    from dcwm_pipeline.data.sources import load_datasets
    from dcwm_pipeline.data.stats import dataset_stats
    from dcwm_pipeline.data.summary import summarize, validate
    from dcwm_pipeline.errors import DcwmError

    _, cases = corpus
    path = cases[name].path
    message = f"images/cam frames are {size} px, the metadata's image_size is 8×8"
    with open_dataset(path) as reader:
        assert reader.frame_shapes(0)["cam"][1:] == (*map(int, size.split("×")), 3)
        with pytest.raises(DcwmError, match=message):
            reader.episode(0)
        with pytest.raises(DcwmError, match=message):
            dataset_stats(reader)
        assert message in summarize(reader).problems[0]
    with open_dataset(path, allow_damaged=True) as reader:
        report = validate(reader)
    assert not report.ok and message in report.problems[0] and report.episodes == 2
    with pytest.raises(DcwmError, match=message):
        load_datasets([path])
    with pytest.raises(DcwmError, match=message):
        convert_dataset(path, "hdf5", tmp_path / "c.hdf5", force=True)
    assert not list(tmp_path.iterdir())
    result = invoke("datasets", "convert", str(path), "--to", "hdf5", "--out", str(tmp_path / "c.hdf5"))
    assert_one_line(result.returncode, result.stderr, result.stdout)
    assert "refused before decoding" in result.stderr and not list(tmp_path.iterdir())
    assert decoded == []


def test_hdf5_frames_larger_than_the_metadata_are_refused_before_they_are_read(corpus, monkeypatch):
    import h5py

    from dcwm_pipeline.data import HDF5Reader
    from dcwm_pipeline.data.sources import load_datasets
    from dcwm_pipeline.data.summary import summarize, validate
    from dcwm_pipeline.errors import DcwmError

    _, cases = corpus
    path = cases["hdf5/images_larger_than_metadata"].path
    reads: list[str] = []
    getitem = h5py.Dataset.__getitem__

    def counting_getitem(self, key):
        reads.append(self.name)
        return getitem(self, key)

    monkeypatch.setattr(h5py.Dataset, "__getitem__", counting_getitem)
    message = "images/cam frames are 512×512 px, the metadata's image_size is 8×8"
    with HDF5Reader(path, allow_damaged=True) as reader:
        with pytest.raises(DcwmError, match=message):
            reader.episode(0)
        report = validate(reader)
        assert any(message in p for p in report.problems) and not any("damaged" in p for p in report.problems)
        assert any(message in p for p in summarize(reader).problems)
    with pytest.raises(DcwmError, match=message):
        load_datasets([path])
    assert "/episode_0/images/cam" not in reads and "/episode_1/images/cam" in reads  # episode 1's frames are fine


INVALID_BUT_READABLE = [
    "mcap/no_action_topic",
    "mcap/no_reward_topic",
    "mcap/wrong_obs_dim",
    "hdf5/episodes_past_max_episode_steps",
    "mcap/decompression_bomb",
]


@pytest.mark.parametrize("name", INVALID_BUT_READABLE)
def test_inspect_of_invalid_data_summarises_it_and_says_it_is_invalid(corpus, decoded, name):
    import json

    _, cases = corpus
    path = str(cases[name].path)
    verdict = invoke("datasets", "validate", path)
    problems = [line for line in verdict.stderr.splitlines() if line.startswith("invalid:")]
    assert verdict.returncode == 1 and problems
    result = invoke("datasets", "inspect", path)
    assert result.returncode == 1 and "episodes" in result.stdout and "invalid: " in result.stdout
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith(f"invalid: {len(problems)} problem"), result.stderr
    assert f"dcwm datasets validate {path} lists them" in lines[0]
    as_json = invoke("datasets", "inspect", "--json", path)
    summary = json.loads(as_json.stdout)
    assert as_json.returncode == 1 and summary["valid"] is False and len(summary["problems"]) == len(problems)
    if name == "mcap/decompression_bomb":
        assert decoded == [] and summary["image_shapes"] == {"cam": [3000, 3000, 3]}


def test_inspect_of_valid_data_exits_0_without_decoding_a_frame(corpus, decoded):
    import json

    _, cases = corpus
    for name in ("hdf5/base", "lerobot/base_with_camera"):
        result = invoke("datasets", "inspect", "--json", str(cases[name].path))
        summary = json.loads(result.stdout)
        assert result.returncode == 0 and result.stderr == "" and summary["valid"] and summary["problems"] == []
        assert summary["image_shapes"] == {"cam": [8, 8, 3]}
    assert decoded == []


def test_convert_refuses_invalid_input_unless_forced(corpus, tmp_path):
    from dcwm_pipeline.data import open_dataset

    _, cases = corpus
    path = str(cases["hdf5/episodes_past_max_episode_steps"].path)
    out = tmp_path / "c.mcap"
    refused = invoke("datasets", "convert", path, "--to", "mcap", "--out", str(out))
    assert_one_line(refused.returncode, refused.stderr, refused.stdout)
    assert (
        "episode 0: episode has 6 steps, more than max_episode_steps 3" in refused.stderr
        and "--force" in refused.stderr
    )
    assert not list(tmp_path.iterdir())
    forced = invoke("datasets", "convert", path, "--to", "mcap", "--out", str(out), "--force")
    assert forced.returncode == 0, forced.stderr
    with open_dataset(out) as reader:
        assert (
            len(reader) == 2
            and reader.metadata.max_episode_steps == 3
            and reader.episode(0).images["cam"].shape == (7, 8, 8, 3)
        )
    verdict = invoke("datasets", "validate", str(out))
    assert verdict.returncode == 1 and "more than max_episode_steps 3" in verdict.stderr  # as invalid as its source


def test_inspect_of_non_finite_rewards_is_its_verdict_alone_and_a_finite_return(tmp_path):
    """No numpy warning before the verdict: the return's mean is over the episodes whose rewards are finite."""
    from hostile_corpus import PLAIN, _mcap_episode, _write_mcap

    bad = _mcap_episode()
    bad["obs"][2][1], bad["act"][1][0], bad["rew"][1] = float("inf"), float("nan"), (float("inf"), False)
    path = _write_mcap(tmp_path / "nonfinite.mcap", PLAIN.to_json(), [bad, _mcap_episode()])
    result = run("datasets", "inspect", path)  # a fresh interpreter: its default warning filters
    assert_one_line(result.returncode, result.stderr, result.stdout, codes=(1,))
    assert len([line for line in result.stderr.splitlines() if line.strip()]) == 1, result.stderr
    assert "non-finite values" in result.stderr and "(1 episode(s) with non-finite rewards left out)" in result.stdout
    assert "nan" not in result.stdout.replace("non-finite", "")


def test_merge_and_push_refuse_invalid_episodes_unless_forced(corpus, tmp_path, hub):
    """As convert does: nothing invalid is passed on as a new, clean-looking dataset, here or on the Hub."""
    _, cases = corpus
    path = str(cases["hdf5/episodes_past_max_episode_steps"].path)
    out = tmp_path / "m.hdf5"
    refused = invoke("datasets", "merge", path, path, "--out", str(out))
    assert_one_line(refused.returncode, refused.stderr, refused.stdout)
    assert (
        "episode 0: episode has 6 steps, more than max_episode_steps 3" in refused.stderr
        and "--force" in refused.stderr
    )
    assert not out.exists()
    forced = invoke("datasets", "merge", path, path, "--out", str(out), "--force")
    assert forced.returncode == 0 and "4 episodes" in forced.stdout, forced.stderr
    refused = invoke("datasets", "push", path, "--repo-id", "alice/bad")
    assert_one_line(refused.returncode, refused.stderr, refused.stdout)
    assert "more than max_episode_steps 3" in refused.stderr and hub.state.calls() == []  # the Hub was not asked
    forced = invoke("datasets", "push", path, "--repo-id", "alice/bad", "--force")
    assert forced.returncode == 0, forced.stderr
    assert "alice/bad" in hub.state.repos


def test_state_based_training_decodes_no_frame(corpus, small_datasets, decoded, tmp_path):
    """pretrain (and finetune's replay, through load_datasets) never looks at a frame, so none is decoded."""
    from dcwm_pipeline.data.sources import load_datasets
    from dcwm_pipeline.training.offline import PretrainConfig, pretrain

    _, cases = corpus
    loaded = load_datasets([cases["lerobot/base_with_camera"].path, cases["hdf5/base"].path])
    assert len(loaded.episodes) == 4 and all(ep.images == {} for ep in loaded.episodes)
    res = pretrain(
        PretrainConfig(
            datasets=(str(small_datasets["mcap"]),), preset="tiny", steps=2, out=str(tmp_path / "run"), eval_every=1000
        )
    )
    assert (res.run_dir / "checkpoints" / "last").exists()
    assert decoded == []
