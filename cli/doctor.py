"""`dcwm doctor`: is this installation able to run the pipeline?"""

from __future__ import annotations

import importlib.metadata
import os
import time

import typer
from rich.table import Table

from .common import console, user_errors

PACKAGES = (
    "dcwm",
    "torch",
    "lerobot",
    "mujoco",
    "metaworld",
    "dm-control",
    "gymnasium",
    "numpy",
    "h5py",
    "mcap",
    "minari",
    "typer",
)


@user_errors
def doctor_command(tasks: bool = typer.Option(False, "--tasks", help="Also list every available task id.")) -> None:
    """Check versions, headless rendering and that an environment steps; exit 1 if a check fails.

    Example: dcwm doctor --tasks
    """
    from dcwm_pipeline.envs import list_tasks, make_env
    from dcwm_pipeline.errors import DcwmError

    versions = Table(title="packages")
    versions.add_column("package")
    versions.add_column("version")
    for name in PACKAGES:
        try:
            versions.add_row(name, importlib.metadata.version(name))
        except importlib.metadata.PackageNotFoundError:
            versions.add_row(name, "[red]not installed[/]")
    console.print(versions)

    checks = Table(title="checks")
    checks.add_column("check")
    checks.add_column("result")
    failed = False

    def run(label: str, fn) -> None:
        nonlocal failed
        start = time.perf_counter()
        try:
            detail = fn()
            checks.add_row(label, f"[green]ok[/] {detail} ({time.perf_counter() - start:.2f} s)")
        except (DcwmError, Exception) as exc:  # doctor reports every failure instead of stopping at the first
            failed = True
            checks.add_row(label, f"[red]failed[/] {str(exc).splitlines()[0] if str(exc) else type(exc).__name__}")

    def step_mw() -> str:
        env = make_env("mw/reach-v3")
        obs = env.reset(0)
        for _ in range(10):
            env.step(env.raw.action_space.sample() * 0)
        env.close()
        return f"mw/reach-v3 obs {obs.shape}"

    def step_dmc() -> str:
        import numpy as np

        env = make_env("dmc/cartpole-swingup")
        obs = env.reset(0)
        env.step(np.zeros(env.spec.act_dim))
        env.close()
        return f"dmc/cartpole-swingup obs {obs.shape}"

    def render() -> str:
        env = make_env("mw/reach-v3")
        env.reset(0)
        image = env.render("corner2", 128)
        env.close()
        if image.std() < 1:
            raise DcwmError("rendered image is blank")
        return f"MUJOCO_GL={os.environ.get('MUJOCO_GL')} corner2 {image.shape}"

    def video() -> str:
        import imageio_ffmpeg

        return f"ffmpeg {imageio_ffmpeg.get_ffmpeg_version()}"

    def device() -> str:
        import torch

        return (
            f"cuda ({torch.cuda.get_device_name(0)})"
            if torch.cuda.is_available()
            else "cpu (no CUDA device; the CPU is used)"
        )

    run("MetaWorld steps", step_mw)
    run("DMControl steps", step_dmc)
    run("headless rendering", render)
    run("video encoding", video)
    run("torch device", device)
    console.print(checks)
    if tasks:
        for prefix in ("mw", "dmc"):
            console.print(f"[bold]{prefix}[/]: " + " ".join(f"{prefix}/{t}" for t in list_tasks(prefix)))
    if failed:
        raise typer.Exit(1)
