"""Shared fixtures: small real datasets collected once per test session."""

from __future__ import annotations

import warnings
from pathlib import Path

import pytest

warnings.filterwarnings("ignore", module="gymnasium")

from dcwm_pipeline.collect import CollectConfig, collect  # noqa: E402


@pytest.fixture(scope="session")
def small_datasets(tmp_path_factory) -> dict[str, Path]:
    """3 scripted, noisy episodes of mw/reach-v3 with one 32 px camera, written to HDF5 and MCAP."""
    out = tmp_path_factory.mktemp("datasets")
    result = collect(CollectConfig(task="mw/reach-v3", policy="scripted", episodes=3, seed=7, noise=0.1, epsilon=0.05,
                                   formats=("hdf5", "mcap"), out=str(out), cameras=("corner2",), image_size=32))
    return {p.suffix[1:]: p for p in result.paths}
