"""Metrics to `metrics.csv` (one row per logged step, always: plots, resume and the sweep read it), and to
TensorBoard and/or Weights & Biases as the run's `loggers` say; resumable without duplicate rows.

W&B runs offline (a run folder under <run>/wandb/ that `wandb sync` uploads later) unless the user is logged in or
sets WANDB_MODE; its project, entity, group and name come from `--wandb KEY=VALUE`, else W&B's own environment
variables (WANDB_PROJECT, …), else project "dcwm" and the run folder's name. A resumed run continues the same W&B run.
An evaluation's mp4 videos are logged to W&B as videos at the row's step.
"""

from __future__ import annotations

import csv
import netrc
import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

WANDB_ID_FILE = "wandb_id.txt"
VIDEO_KEY = "eval_video"  # the W&B media key of an evaluation's videos


class MetricsLogger:
    def __init__(
        self,
        run_dir: Path,
        columns: list[str],
        resume_step: int | None = None,
        loggers: tuple[str, ...] = ("csv", "tensorboard"),
        wandb: dict[str, str] | None = None,
        config: dict[str, Any] | None = None,
    ) -> None:
        self.path = Path(run_dir) / "metrics.csv"
        self.columns = ["step", *[c for c in columns if c != "step"]]
        kept: list[dict[str, str]] = []
        if resume_step is not None and self.path.exists():  # drop rows logged after the checkpoint we resume from
            with open(self.path, newline="") as fh:
                kept = [row for row in csv.DictReader(fh) if row.get("step") and int(float(row["step"])) <= resume_step]
        self._fh = open(self.path, "w", newline="")
        self._writer = csv.DictWriter(self._fh, fieldnames=self.columns, extrasaction="ignore")
        self._writer.writeheader()
        for row in kept:
            self._writer.writerow(row)
        self._fh.flush()
        self._tb = self._wandb = None
        if "tensorboard" in loggers:
            from torch.utils.tensorboard import SummaryWriter

            self._tb = SummaryWriter(log_dir=str(Path(run_dir) / "tensorboard"), purge_step=resume_step)
        if "wandb" in loggers:
            self._wandb = _wandb_run(Path(run_dir), wandb or {}, config or {}, resume_step is not None)

    def log(self, step: int, metrics: dict[str, Any], videos: Sequence[Path] = ()) -> None:
        """One row; `videos` (mp4 files of an evaluation at this step) go to W&B as videos beside it (TensorBoard's
        video summaries would need moviepy: the files stay in the run folder)."""
        self._writer.writerow(
            {"step": step, **{k: (f"{v:.6g}" if isinstance(v, float) else v) for k, v in metrics.items()}}
        )
        self._fh.flush()
        scalars = {k: v for k, v in metrics.items() if isinstance(v, int | float) and not isinstance(v, bool)}
        if self._tb is not None:
            for key, value in scalars.items():
                self._tb.add_scalar(key, value, step)
        if self._wandb is not None:
            import wandb

            media = (
                {VIDEO_KEY: [wandb.Video(str(p), caption=Path(p).stem, format="mp4") for p in videos]} if videos else {}
            )
            self._wandb.log({**scalars, **media}, step=step)

    def close(self) -> None:
        self._fh.close()
        if self._tb is not None:
            self._tb.close()
        if self._wandb is not None:
            self._wandb.finish()


def wandb_logged_in() -> bool:
    """An API key in the environment or in ~/.netrc (what `wandb login` writes)."""
    if os.environ.get("WANDB_API_KEY"):
        return True
    try:
        return netrc.netrc().authenticators("api.wandb.ai") is not None
    except (OSError, netrc.NetrcParseError):
        return False


def _wandb_run(run_dir: Path, options: dict[str, str], config: dict[str, Any], resume: bool) -> Any:
    import wandb

    id_file = run_dir / WANDB_ID_FILE
    run_id = id_file.read_text().strip() if resume and id_file.is_file() else wandb.util.generate_id()
    id_file.write_text(run_id + "\n")
    mode = os.environ.get("WANDB_MODE") or ("online" if wandb_logged_in() else "offline")
    return wandb.init(
        project=options.get("project") or os.environ.get("WANDB_PROJECT") or "dcwm",
        entity=options.get("entity"),
        group=options.get("group"),
        name=options.get("name") or run_dir.name,
        dir=str(run_dir),
        config=config,
        id=run_id,
        resume="allow" if resume and mode != "offline" else None,
        mode=mode,
        settings=wandb.Settings(console="off", silent=True),
    )
