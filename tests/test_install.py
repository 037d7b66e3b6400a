"""A real wheel, installed into a throwaway venv, finds its presets, recipes, protocols and reference table.

The editable install reads the source tree's configs/; only a built wheel shows what a `pip install` user gets.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import sysconfig
import zipfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
SOURCES = ("pyproject.toml", "README.md", "dcwm_pipeline", "cli", "configs")  # what the build reads


def _sh(*cmd, cwd, timeout=120):
    result = subprocess.run(
        [str(c) for c in cmd],
        capture_output=True,
        text=True,
        cwd=cwd,
        timeout=timeout,
        env={**os.environ, "COLUMNS": "200", "OMP_NUM_THREADS": "1", "PYTHONPATH": ""},
    )
    assert result.returncode == 0, result.stdout + result.stderr
    return result.stdout


@pytest.fixture(scope="module")
def installed(tmp_path_factory) -> tuple[Path, Path]:
    """(python of a fresh venv holding only the dcwm wheel, the wheel); the dependencies come from this venv."""
    tmp = tmp_path_factory.mktemp("wheel")
    src = tmp / "src"  # a copy, so the build leaves no build/ or egg-info in the checkout
    src.mkdir()
    for name in SOURCES:
        if (ROOT / name).is_dir():
            shutil.copytree(
                ROOT / name,
                src / name,
                symlinks=True,
                ignore=shutil.ignore_patterns("__pycache__", "cli", "*.egg-info")
                if name == "dcwm_pipeline"
                else shutil.ignore_patterns("__pycache__"),
            )
        else:
            shutil.copy2(ROOT / name, src / name)
    build = subprocess.run(
        [
            sys.executable,
            "-m",
            "pip",
            "wheel",
            "--no-deps",
            "--no-build-isolation",
            "--no-index",
            "-w",
            str(tmp / "dist"),
            str(src),
        ],
        capture_output=True,
        text=True,
        timeout=300,
    )
    if (
        build.returncode != 0
        and "No module named" in build.stderr
        and ("setuptools" in build.stderr or "pip" in build.stderr)
    ):
        pytest.skip(f"cannot build a wheel offline here: {build.stderr.strip().splitlines()[-1]}")
    assert build.returncode == 0, build.stdout + build.stderr
    (wheel,) = (tmp / "dist").glob("dcwm-*.whl")
    venv = tmp / "venv"
    _sh(sys.executable, "-m", "venv", "--without-pip", venv, cwd=tmp)
    python = venv / "bin" / "python"
    _sh(sys.executable, "-m", "pip", "--python", python, "install", "--no-deps", "--no-index", wheel, cwd=tmp)
    # Reuse the installed dependencies without their editable dcwm: a path in a .pth joins sys.path after the
    # venv's own site-packages, and the .pth files inside it (the editable finder) are not run.
    purelib = Path(_sh(python, "-c", "import sysconfig; print(sysconfig.get_path('purelib'))", cwd=tmp).strip())
    (purelib / "dependencies.pth").write_text(sysconfig.get_path("purelib") + "\n")
    return python, wheel


def test_wheel_carries_every_file_of_configs(installed):
    _python, wheel = installed
    names = set(zipfile.ZipFile(wheel).namelist())
    source = {
        f"dcwm_pipeline/configs/{p.relative_to(ROOT / 'configs').as_posix()}"
        for p in (ROOT / "configs").rglob("*")
        if p.is_file()
    }
    assert source and source <= names, sorted(source - names)
    assert "dcwm_pipeline/evaluation/reference_mw_success.csv" in names


def test_installed_package_loads_presets_recipes_and_protocols_outside_the_source_tree(installed, tmp_path):
    python, _wheel = installed
    out = _sh(
        python,
        "-c",
        "\n".join(
            [
                "import dcwm_pipeline, dcwm_pipeline.config as c",
                "from dcwm_pipeline.config import load_recipe",
                "from dcwm_pipeline.envs import load_env_config",
                "from dcwm_pipeline.evaluation.plots import reference_curves",
                "from dcwm_pipeline.agent.config import load_agent_config",
                "print(dcwm_pipeline.__file__); print(c.CONFIGS_DIR)",
                "for preset in ('tiny', 'small', 'paper'): assert load_agent_config(preset, "
                "recipe='offline-to-online').preset == preset",
                "assert load_recipe('paper').name == 'paper'",
                "assert load_env_config('mw').max_env_steps > 0 and load_env_config('dmc').max_env_steps > 0",
                "assert reference_curves('reach-v3')",
            ]
        ),
        cwd=tmp_path,
    )
    package, configs = out.split()
    venv = python.parent.parent
    assert Path(package).is_relative_to(venv) and Path(configs) == Path(package).parent / "configs", out


def test_installed_cli_collects_and_pretrains_with_a_preset_and_recipe(installed, tmp_path):
    python, _wheel = installed
    dcwm = [python, "-m", "dcwm_pipeline.cli.app"]
    assert "--preset" in _sh(*dcwm, "pretrain", "--help", cwd=tmp_path)
    assert "Usage" in _sh(python.parent / "dcwm", "--help", cwd=tmp_path)  # the console script
    _sh(
        *dcwm,
        "collect",
        "--task",
        "mw/reach-v3",
        "--episodes",
        "1",
        "--out",
        "data",
        "--name",
        "reach",
        "--env",
        "max_env_steps=40",
        cwd=tmp_path,
    )
    _sh(
        *dcwm,
        "pretrain",
        "--dataset",
        "data/reach.hdf5",
        "--preset",
        "tiny",
        "--recipe",
        "paper",
        "--steps",
        "4",
        "--eval-every",
        "2",
        "--log-every",
        "2",
        "--checkpoint-every",
        "4",
        "--device",
        "cpu",
        "--out",
        "run",
        cwd=tmp_path,
    )
    assert (tmp_path / "run").is_dir() and any((tmp_path / "run").rglob("model.safetensors"))
