"""What the test modules share: fixtures, and plain helpers they import from here (`from conftest import …`).

Test modules import nothing from each other. Besides this file, three support modules (no tests in them) stay on their
own because they are large and used by one or two modules each: `hostile_corpus.py` (builds the hostile-input
corpus), `hostile_readers.py` (runs every reader over it under a watchdog) and `hub_standin.py` (a local stand-in for
the Hugging Face Hub's HTTP API).

Running `dcwm`: `invoke(...)` runs a command in this process through Typer's CliRunner (fast: no interpreter start,
no torch import per call) and shows what a user would see — the exit code, stdout and stderr apart, warnings and
log records on stderr as a fresh interpreter prints them; `run(...)` starts a real `dcwm` process, for the tests
where the process boundary is the point (a kill, the entry point's own guard, the installed program). Both return
an object with `.returncode`, `.stdout` and `.stderr`, so `assert_user_error` checks either.
"""

from __future__ import annotations

import logging
import os
import subprocess
import sys
import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

warnings.filterwarnings("ignore", module="gymnasium")

from hub_standin import HubStandIn  # noqa: E402

from dcwm_pipeline.collect import CollectConfig, collect  # noqa: E402
from dcwm_pipeline.data import DatasetMetadata, Episode  # noqa: E402
from dcwm_pipeline.data.replay import ReplayBuffer  # noqa: E402

# ------------------------------------------------------------------------------------------ running `dcwm`

DCWM = [sys.executable, "-m", "dcwm_pipeline.cli.app"]  # this interpreter, so the code under test is this checkout's


def run(*args, cwd=None, timeout=600) -> subprocess.CompletedProcess:
    """`dcwm ARGS` as a user runs it: a new process through the entry point (`main()`, its guard and exit codes)."""
    return subprocess.run(
        [*DCWM, *map(str, args)],
        capture_output=True,
        text=True,
        cwd=cwd,
        timeout=timeout,
        env={**os.environ, "COLUMNS": "200"},
    )


@dataclass
class Invoked:
    """What `invoke` saw: the same fields a `subprocess.CompletedProcess` has."""

    returncode: int
    stdout: str
    stderr: str


class _CurrentStderr:
    """A stream that is whatever sys.stderr is when written to (CliRunner swaps it while a command runs)."""

    def write(self, text: str) -> int:
        return sys.stderr.write(text)

    def flush(self) -> None:
        sys.stderr.flush()


def _own_handler(handler: logging.Handler) -> bool:
    return not type(handler).__module__.startswith("_pytest")


class _LastResort(logging.Handler):
    """Python's last-resort log handler (WARNING and up, the bare message, on stderr) for a record that finds no
    handler of the program's own: in a test, pytest's log capture handlers would otherwise swallow it."""

    def __init__(self) -> None:
        super().__init__(logging.WARNING)

    def emit(self, record: logging.LogRecord) -> None:
        logger: logging.Logger | None = logging.getLogger(record.name)
        while logger is not None:
            if any(h is not self and _own_handler(h) for h in logger.handlers):
                return  # that handler prints it, as in a process of its own
            logger = logger.parent if logger.propagate else None
        sys.stderr.write(record.getMessage() + "\n")


class _LogsOnStderr:
    """While a command runs: the stderr log handlers libraries made at import write to the command's stderr, and a
    record no handler takes reaches it as in a fresh interpreter."""

    def __enter__(self):
        err = (sys.stderr, sys.__stderr__)
        loggers = [
            logging.getLogger(),
            *(v for v in logging.Logger.manager.loggerDict.values() if isinstance(v, logging.Logger)),
        ]
        self.swapped = [
            (h, h.stream)
            for lg in loggers
            for h in lg.handlers
            if type(h) is logging.StreamHandler and _own_handler(h) and h.stream in err
        ]
        for handler, _ in self.swapped:
            handler.stream = _CurrentStderr()
        self.last_resort = _LastResort()
        logging.getLogger().addHandler(self.last_resort)
        return self

    def __exit__(self, *exc):
        logging.getLogger().removeHandler(self.last_resort)
        for handler, stream in self.swapped:
            handler.stream = stream


def _show_warning(message, category, filename, lineno, file=None, line=None) -> None:
    sys.stderr.write(warnings.formatwarning(message, category, filename, lineno, line))


def invoke(*args, env: dict[str, str] | None = None) -> Invoked:
    """`dcwm ARGS` in this process (Typer's CliRunner on the app `main()` runs), with stdout and stderr apart.

    Warnings are shown as a fresh interpreter shows them (its default filters, on stderr) and log records of
    WARNING and up reach stderr, so "exactly one line on stderr" means what it means for a user. An exception that
    escapes the command's own guard (`user_errors`) is raised here: in a process `main()` would report it as an
    internal error (exit 3), which no caller of `invoke` expects.
    """
    from dcwm_pipeline.cli.app import app
    from typer.testing import CliRunner

    with _LogsOnStderr(), warnings.catch_warnings():
        warnings.resetwarnings()
        for category in (DeprecationWarning, PendingDeprecationWarning, ImportWarning, ResourceWarning):
            warnings.simplefilter("ignore", category)  # the interpreter's default filters
        warnings.showwarning = _show_warning  # pytest records warnings; a user sees them on stderr
        result = CliRunner().invoke(
            app, [str(a) for a in args], env={"COLUMNS": "200", **(env or {})}, prog_name="dcwm"
        )
    if result.exception is not None and not isinstance(result.exception, SystemExit):
        raise result.exception
    return Invoked(result.exit_code, result.stdout, result.stderr)


def stderr_lines(result) -> list[str]:
    return [line for line in result.stderr.splitlines() if line.strip()]


def assert_user_error(result, fragment: str) -> None:
    """Exit code 2, no traceback, exactly one line on stderr, starting 'error:' and containing `fragment`."""
    assert result.returncode == 2, result.stdout + result.stderr
    assert "Traceback" not in result.stderr and "Traceback" not in result.stdout
    lines = stderr_lines(result)
    assert len(lines) == 1 and lines[0].startswith("error:") and fragment in lines[0], result.stderr


# ------------------------------------------------------------------------------------------ the slow marker

# A test is `slow` (over ≈ 20 s on 2 CPU cores) when it needs one of these module fixtures (a trained agent, a model
# log, a Ray sweep, a built wheel: each is a real pipeline run) or carries @pytest.mark.slow itself. `-m "not slow"`
# leaves them out; a plain `pytest` runs everything.
SLOW_FIXTURES = {"pretrained", "logged", "grid", "ray_session", "layers", "installed"}


@pytest.hookimpl(tryfirst=True)  # before `-m` deselects
def pytest_collection_modifyitems(config, items):
    for item in items:
        if SLOW_FIXTURES & set(getattr(item, "fixturenames", ())):
            item.add_marker(pytest.mark.slow)


# ------------------------------------------------------------------------------------------ fixtures


@pytest.fixture(scope="session")
def small_datasets(tmp_path_factory) -> dict[str, Path]:
    """3 scripted, noisy episodes of mw/reach-v3 with one 32 px camera, written to HDF5 and MCAP."""
    out = tmp_path_factory.mktemp("datasets")
    result = collect(
        CollectConfig(
            task="mw/reach-v3",
            policy="scripted",
            episodes=3,
            seed=7,
            noise=0.1,
            epsilon=0.05,
            formats=("hdf5", "mcap"),
            out=str(out),
            cameras=("corner2",),
            image_size=32,
        )
    )
    return {p.suffix[1:]: p for p in result.paths}


@pytest.fixture(scope="module")
def isolated_hf_caches(tmp_path_factory):
    """Keep Hugging Face caches out of the home folder.

    Reading a LeRobot dataset makes `datasets` build an Arrow copy of its parquet files in HF_DATASETS_CACHE
    (~/.cache/huggingface/datasets): one copy per distinct dataset folder, which tests create by the dozen. A module
    that reads LeRobot datasets asks for it with `pytestmark = pytest.mark.usefixtures("isolated_hf_caches")`; it
    points that cache (for this process and for the CLI processes it starts) at a temporary folder.
    """
    import datasets.config

    folder = tmp_path_factory.mktemp("hf_datasets_cache")
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("HF_DATASETS_CACHE", str(folder))
        mp.setattr(datasets.config, "HF_DATASETS_CACHE", str(folder))
        yield folder
    assert "HF_DATASETS_CACHE" not in os.environ or os.environ["HF_DATASETS_CACHE"] != str(folder)


# ------------------------------------------------------------------------------------------ small data

FIELDS = ("observations", "actions", "rewards", "terminations", "truncations", "success")

METADATA = DatasetMetadata(
    env_id="mw/test",
    suite="metaworld",
    task="test",
    obs_dim=3,
    act_dim=2,
    action_repeat=2,
    control_freq=40.0,
    max_episode_steps=5,
)


def make_episode(T=5, obs_dim=3, act_dim=2, seed=0) -> Episode:
    rng = np.random.default_rng(seed)
    trunc = np.zeros(T, bool)
    trunc[-1] = True
    return Episode(
        rng.normal(size=(T + 1, obs_dim)).astype(np.float32),
        rng.uniform(-1, 1, (T, act_dim)).astype(np.float32),
        rng.normal(size=T).astype(np.float32),
        np.zeros(T, bool),
        trunc,
        rng.random(T) < 0.5,
        info={"seed": seed},
    )


def assert_same_episode(a: Episode, b: Episode) -> None:
    for name in FIELDS:
        x, y = getattr(a, name), getattr(b, name)
        assert x.dtype == y.dtype and x.shape == y.shape, name
        np.testing.assert_array_equal(x, y, err_msg=name)
    assert a.images.keys() == b.images.keys()
    for cam in a.images:
        np.testing.assert_array_equal(a.images[cam], b.images[cam])
    assert a.info == b.info


# ------------------------------------------------------------------------------------------ a small agent

TINY = dict(
    latent_dim=8, mlp_dim=32, enc_dim=32, batch_size=32, num_samples=32, num_pi_trajs=4, num_elites=8, iterations=2
)


def toy_buffer(cfg, episodes: int = 8, T: int = 30) -> ReplayBuffer:
    """A deterministic linear system for an AgentConfig `cfg`: the next observation is a fixed function of (obs,
    action)."""
    rng = np.random.default_rng(0)
    buf = ReplayBuffer(6, 2, cfg.horizon, cfg.n_step, cfg.gamma)
    A = rng.normal(size=(6, 6)) * 0.3
    B = rng.normal(size=(2, 6))
    for _ in range(episodes):
        obs = [rng.normal(size=6)]
        acts = rng.uniform(-1, 1, (T, 2))
        for a in acts:
            obs.append(np.tanh(obs[-1] @ A + a @ B))
        obs = np.array(obs, np.float32)
        trunc = np.zeros(T, bool)
        trunc[-1] = True
        buf.add(
            Episode(
                obs,
                acts.astype(np.float32),
                -np.abs(obs[1:, 0]).astype(np.float32),
                np.zeros(T, bool),
                trunc,
                np.zeros(T, bool),
            )
        )
    return buf


@pytest.fixture(scope="session")
def hub_server():
    """One stand-in Hub on 127.0.0.1 for the session (huggingface_hub reads HF_ENDPOINT once, at import)."""
    with HubStandIn() as standin:
        yield standin


@pytest.fixture
def hub(hub_server, monkeypatch, tmp_path):
    """The stand-in with no repositories, huggingface_hub pointed at it, and caches kept in tmp_path."""
    hub_server.reset()
    monkeypatch.setenv("HF_ENDPOINT", hub_server.url)
    monkeypatch.setenv("HF_TOKEN", "hf_stand_in_token")
    monkeypatch.setenv("HF_HOME", str(tmp_path / "hf_home"))
    monkeypatch.setenv("DCWM_CACHE", str(tmp_path / "dcwm_cache"))
    import huggingface_hub.constants as constants
    import huggingface_hub.file_download as file_download

    # What HF_ENDPOINT set before the import would have given (another test may have imported huggingface_hub)
    template = hub_server.url + "/{repo_id}/resolve/{revision}/{filename}"
    monkeypatch.setattr(constants, "ENDPOINT", hub_server.url)
    monkeypatch.setattr(constants, "HUGGINGFACE_CO_URL_TEMPLATE", template)
    monkeypatch.setattr(file_download, "HUGGINGFACE_CO_URL_TEMPLATE", template)
    return hub_server


@pytest.fixture(scope="session")
def pretrained(tmp_path_factory):
    """A tiny reach agent pretrained by the CLI (`<root>/pre`, its data in `<root>/data`), read-only for the tests."""
    root = tmp_path_factory.mktemp("pipeline")
    assert run("collect", "--episodes", 2, "--out", root / "data").returncode == 0
    res = run(
        "pretrain",
        "--dataset",
        root / "data" / "reach-v3_scripted.hdf5",
        "--preset",
        "tiny",
        "--steps",
        5,
        "--prior-steps",
        5,
        "--out",
        root / "pre",
    )
    assert res.returncode == 0, res.stderr
    return root
