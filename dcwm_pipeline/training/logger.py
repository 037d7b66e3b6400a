"""Metrics to `metrics.csv` (one row per logged step) and TensorBoard, resumable without duplicate rows."""

from __future__ import annotations

import csv
from pathlib import Path
from typing import Any


class MetricsLogger:
    def __init__(self, run_dir: Path, columns: list[str], resume_step: int | None = None, tensorboard: bool = True) -> None:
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
        self._tb = None
        if tensorboard:
            from torch.utils.tensorboard import SummaryWriter

            self._tb = SummaryWriter(log_dir=str(Path(run_dir) / "tensorboard"), purge_step=resume_step)

    def log(self, step: int, metrics: dict[str, Any]) -> None:
        self._writer.writerow({"step": step, **{k: (f"{v:.6g}" if isinstance(v, float) else v) for k, v in metrics.items()}})
        self._fh.flush()
        if self._tb is not None:
            for key, value in metrics.items():
                if isinstance(value, int | float):
                    self._tb.add_scalar(key, value, step)

    def close(self) -> None:
        self._fh.close()
        if self._tb is not None:
            self._tb.close()
