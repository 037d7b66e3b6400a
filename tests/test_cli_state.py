"""The CLI keeps no module-level state: the output a disk-full message names belongs to the command that noted it."""

import errno

import pytest
import typer
from dcwm_pipeline.cli.common import OUTPUT, note_output, user_errors


def test_a_commands_output_is_named_in_its_disk_full_error_and_forgotten_after_it(capsys):
    @user_errors
    def writes(out):
        note_output(out)
        raise OSError(errno.ENOSPC, "No space left on device")

    @user_errors
    def notes_only(out):
        note_output(out)

    with pytest.raises(typer.Exit) as exit_info:
        writes("runs/a")
    assert exit_info.value.exit_code == 2
    assert "disk full: no space left on device writing runs/a" in capsys.readouterr().err
    assert OUTPUT.get() is None
    notes_only("runs/b")
    assert OUTPUT.get() is None  # the next command in this process starts without it
    with pytest.raises(typer.Exit):
        user_errors(lambda: (_ for _ in ()).throw(OSError(errno.ENOSPC, "No space left on device")))()
    assert "writing runs/" not in capsys.readouterr().err
