"""The root `dcwm` Typer app: one command per pipeline stage."""

from __future__ import annotations

import typer

from . import agents, datasets, sweep
from .collect import collect_command
from .doctor import doctor_command
from .evaluate import evaluate_command
from .finetune import finetune_command
from .pretrain import pretrain_command

app = typer.Typer(
    name="dcwm",
    help="Discrete Codebook World Models: collect data, pretrain, fine-tune, evaluate, share datasets and agents, "
    "sweep grids on Ray.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_show_locals=False,
)
app.command("collect")(collect_command)
app.command("pretrain")(pretrain_command)
app.command("finetune")(finetune_command)
app.command("evaluate")(evaluate_command)
app.add_typer(datasets.app, name="datasets")
app.add_typer(agents.app, name="agents")
app.command("doctor")(doctor_command)
app.add_typer(sweep.app, name="sweep")


def main() -> None:
    """The `dcwm` entry point: nothing escapes as a traceback (exit codes: docs/guide/dataset-format.md, "Exit
    codes")."""
    from dcwm_pipeline.runtime import keep_freed_memory

    from .common import guarded

    keep_freed_memory()  # the CPU loops reuse their large tensors' memory (dcwm_pipeline/runtime.py)
    guarded(app)


if __name__ == "__main__":
    main()
