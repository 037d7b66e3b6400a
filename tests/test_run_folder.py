"""Run folders: one default name for every command, one refusal of an existing output, resume / overwrite."""

import subprocess
import sys
from contextlib import ExitStack
from datetime import datetime
from pathlib import Path

import pytest

from dcwm_pipeline.errors import DcwmError
from dcwm_pipeline.run_folder import already_exists, default_run_dir, prepare_out_dir, prepare_run_dir

ROOT = Path(__file__).resolve().parent.parent


def test_every_command_names_its_default_folder_one_way():
    now = datetime(2026, 12, 17, 13, 30, 5)
    assert default_run_dir("pretrain", "mw/reach-v3", "small", 0, now) == Path(
        "runs/pretrain/20261217-133005_mw-reach-v3_small_0"
    )
    assert default_run_dir("finetune", "dmc/walker-walk", "scratch", 2, now) == Path(
        "runs/finetune/20261217-133005_dmc-walker-walk_scratch_2"
    )
    assert (
        default_run_dir("evaluate", "mw/push-v3", "mppi", 10_000_000, now).name
        == "20261217-133005_mw-push-v3_mppi_10000000"
    )


def test_the_refusal_of_an_existing_output_is_written_once():
    assert str(already_exists(Path("a/b"))) == "a/b already exists; pass --overwrite to replace it"
    assert (
        str(already_exists("run", resumable=True))
        == "run already exists; pass --resume to continue it or --overwrite to replace it"
    )
    writers = [p for p in (ROOT / "dcwm_pipeline").rglob("*.py") if "already exists;" in p.read_text()]
    writers += [p for p in (ROOT / "cli").rglob("*.py") if "already exists;" in p.read_text()]
    assert [p.relative_to(ROOT).as_posix() for p in writers] == ["dcwm_pipeline/run_folder.py"]


def _prepare(run, resume=False, overwrite=False, check=None, command="pretrain"):
    """prepare_run_dir with its claim released at once (the command's run would hold it until it ends)."""
    with ExitStack() as held:
        return prepare_run_dir(run, resume, overwrite, check or (lambda _: None), command, held)


def _prepare_out(out, overwrite=False):
    with ExitStack() as held:
        prepare_out_dir(out, overwrite, "evaluate", held)


def test_a_run_folder_is_refused_resumed_or_replaced(tmp_path):
    run = tmp_path / "run"
    checked = []
    with ExitStack() as held:
        assert prepare_run_dir(run, False, False, checked.append, "pretrain", held) is False and run.is_dir()
        assert [p.name for p in run.iterdir()] == [".dcwm-claim"]  # claimed while it runs
    assert not run.exists()  # a run that wrote nothing leaves nothing
    assert _prepare(run) is False
    run.mkdir()
    (run / "metrics.csv").write_text("x")
    with pytest.raises(DcwmError, match="pass --resume to continue it or --overwrite"):
        _prepare(run)
    assert _prepare(run, resume=True, check=checked.append) is True and checked == [run]
    assert [p.name for p in run.iterdir()] == ["metrics.csv"]  # the claim is gone with its run
    (run / "config.yaml").write_text("command: finetune\n")
    with pytest.raises(
        DcwmError, match=f"^{run} is a finetune run: `dcwm pretrain --resume` continues pretrain runs only"
    ):
        _prepare(run, resume=True, check=checked.append)
    assert checked == [run]  # refused before its checkpoint is read
    assert _prepare(run, overwrite=True) is False
    assert run.is_dir() and not any(run.iterdir())
    with pytest.raises(DcwmError, match="nothing to resume"):
        _prepare(tmp_path / "new", resume=True)
    assert not (tmp_path / "new").exists()
    (tmp_path / "file").write_text("")
    with pytest.raises(DcwmError, match="is a file, not a run folder"):
        _prepare(tmp_path / "file", overwrite=True)
    out = tmp_path / "eval"
    out.mkdir()
    _prepare_out(out)  # empty: nothing to refuse
    (out / "eval_info.json").write_text("{}")
    with pytest.raises(DcwmError, match=f"^{out} already exists; pass --overwrite to replace it$"):
        _prepare_out(out)
    _prepare_out(out, overwrite=True)
    assert out.is_dir() and not any(out.iterdir())


def test_the_run_folder_module_needs_no_torch():
    code = "import sys, dcwm_pipeline.run_folder; assert 'torch' not in sys.modules, 'torch'"
    assert subprocess.run([sys.executable, "-c", code], capture_output=True, text=True).returncode == 0
