"""The `dcwm` command line as a user meets it: exit codes, one-line errors, help.

The error and help checks run in this process (`invoke`, Typer's CliRunner); two tests start real `dcwm` processes
(`run`) because the process is the point: the end-to-end collect → inspect → validate goes through the entry point
`main()` (its guard, its memory setting) as a user's shell does, and `doctor` checks headless rendering, which is
chosen once per process before MuJoCo loads."""

import re
import shlex

import pytest
import typer
from conftest import assert_user_error, invoke, run
from dcwm_pipeline.cli.app import app


@pytest.mark.slow
def test_collect_inspect_validate_end_to_end(tmp_path):
    result = run(
        "collect",
        "--task",
        "mw/reach-v3",
        "--policy",
        "scripted",
        "--episodes",
        "2",
        "--seed",
        "0",
        "--format",
        "hdf5,mcap",
        "--out",
        str(tmp_path),
        "--cameras",
        "corner2",
        "--image-size",
        "32",
    )
    assert result.returncode == 0, result.stderr
    assert "success_any 100.0%" in result.stdout
    for ext in ("hdf5", "mcap"):
        path = tmp_path / f"reach-v3_scripted.{ext}"
        inspect = run("datasets", "inspect", str(path))
        assert inspect.returncode == 0 and "images/corner2" in inspect.stdout and "any 100.0%" in inspect.stdout
        validate = run("datasets", "validate", str(path))
        assert validate.returncode == 0 and "valid" in validate.stdout and "2 episodes, 200 steps" in validate.stdout
    as_json = run("datasets", "inspect", "--json", str(tmp_path / "reach-v3_scripted.hdf5"))
    import json

    assert json.loads(as_json.stdout)["episodes"] == 2
    again = run("collect", "--episodes", "1", "--format", "hdf5,mcap", "--out", str(tmp_path))
    assert_user_error(again, "already exists; pass --overwrite")
    assert (tmp_path / "reach-v3_scripted.mcap").stat().st_size > 0  # nothing already written was lost
    assert run("collect", "--episodes", "1", "--format", "mcap", "--out", str(tmp_path), "--overwrite").returncode == 0


@pytest.mark.parametrize(
    "args, fragment",
    [
        (["collect", "--task", "mw/reach-v9"], "unknown task 'mw/reach-v9'; did you mean"),
        (["collect", "--task", "cartpole"], "unknown environment"),
        (["collect", "--policy", "expert"], "unknown policy 'expert'"),
        (["collect", "--task", "dmc/walker-walk", "--policy", "scripted"], "scripted policy exists only for MetaWorld"),
        (["collect", "--cameras", "nope"], "unknown camera 'nope'"),
        (["collect", "--format", "parquet"], "unknown format parquet"),
        (["collect", "--episodes", "0"], "--episodes must be"),
        (["collect", "--env", "action_repeat"], "--env 'action_repeat' must look like key=value"),
        (["collect", "--env", "frame_skip=3"], "unknown config key(s) frame_skip for EnvConfig"),
        (["collect", "--env", "max_env_steps=0"], "max_env_steps (--env max_env_steps=…) must be in [1, 1000000]"),
    ],
)
def test_bad_collect_input_is_one_line_and_exit_2(tmp_path, args, fragment):
    assert_user_error(
        invoke(*args, "--episodes" if "--episodes" not in args else "--seed", "1", "--out", str(tmp_path)), fragment
    )


def test_unwritable_output_is_a_user_error(tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("x")
    assert_user_error(invoke("collect", "--episodes", "1", "--out", str(blocker / "sub")), "cannot create folder")


def test_bad_files_given_to_inspect_and_validate(tmp_path, small_datasets):
    (tmp_path / "junk.hdf5").write_bytes(b"not a dataset")
    data = small_datasets["hdf5"].read_bytes()
    (tmp_path / "cut.hdf5").write_bytes(data[: len(data) // 3])
    mcap = small_datasets["mcap"].read_bytes()
    (tmp_path / "cut.mcap").write_bytes(mcap[: len(mcap) // 2])
    for command in ("inspect", "validate"):
        assert_user_error(invoke("datasets", command, str(tmp_path / "junk.hdf5")), "neither an HDF5 nor an MCAP")
        assert_user_error(invoke("datasets", command, str(tmp_path / "cut.hdf5")), "corrupt or truncated HDF5")
        assert_user_error(invoke("datasets", command, str(tmp_path / "cut.mcap")), "truncated or corrupt at byte")
        assert_user_error(invoke("datasets", command, str(tmp_path / "missing.mcap")), "dataset not found")
    recovered = invoke("datasets", "inspect", "--recover", str(tmp_path / "cut.mcap"))
    assert recovered.returncode == 0 and "interrupted" in recovered.stdout


def _commands(command, path=()):
    """Every command of the app, groups and subcommands included, as (words after `dcwm`, click command)."""
    yield path, command
    for name, sub in getattr(command, "commands", {}).items():
        yield from _commands(sub, (*path, name))


def test_every_command_and_subcommand_has_help_with_its_options_and_an_example_that_parses():
    commands = list(_commands(typer.main.get_command(app)))
    assert {" ".join(p) for p, _ in commands} >= {
        "collect",
        "pretrain",
        "finetune",
        "evaluate",
        "doctor",
        "datasets convert",
        "datasets push",
        "sweep",
        "sweep report",
    }
    for path, command in commands:
        result = invoke(*path, "--help")
        out = result.stdout
        assert result.returncode == 0, result.stderr
        assert re.search(r"Usage: dcwm " + re.escape(" ".join((*path, "[OPTIONS]"))), out), out
        assert len(out.splitlines()) < 80, path
        options = {
            o
            for p in command.params
            if not getattr(p, "hidden", False)  # hidden: a flag of other commands, named in its one-line error
            for o in (*p.opts, *p.secondary_opts)
            if o.startswith("-")
        }
        assert {o for o in options if o.startswith("--")} <= set(re.findall(r"--[a-z][a-z-]*", out)), path
        for name in getattr(command, "commands", {}):
            assert re.search(rf"│ {name} ", out), (path, name)
        if hasattr(command, "commands") and not command.invoke_without_command:
            continue  # a group without a command of its own lists its subcommands
        examples = re.findall(r"Example: (dcwm .+)", out)
        assert examples, f"dcwm {' '.join(path)} --help shows no example"
        for example in examples:
            words = shlex.split(example)
            assert words[1 : 1 + len(path)] == list(path), example
            command.make_context(path[-1], words[1 + len(path) :])  # the example's options and arguments parse


def test_doctor_checks_rendering_and_stepping():
    result = run("doctor")
    assert result.returncode == 0, result.stdout + result.stderr
    assert "headless rendering" in result.stdout and "failed" not in result.stdout


def test_pyproject_lists_every_package_so_a_wheel_install_is_complete():
    import tomllib
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    listed = set(tomllib.loads((root / "pyproject.toml").read_text())["tool"]["setuptools"]["packages"])
    found = {".".join(p.parent.relative_to(root).parts) for p in (root / "dcwm_pipeline").rglob("__init__.py")}
    configs = {"dcwm_pipeline.configs"} | {
        f"dcwm_pipeline.configs.{d.name}" for d in (root / "configs").iterdir() if d.is_dir()
    }
    assert found | {"dcwm_pipeline.cli"} | configs == listed  # configs/ and each folder in it ship as package data


# Each kind of setting has one flag, the same on every command: --set the agent (pretrain, finetune; planner keys
# included while training), --env the protocol (collect, finetune, evaluate), --plan a trained agent's planner
# (collect, evaluate). A key given to another flag is one line naming the right one.
@pytest.mark.parametrize(
    "args, fragment",
    [
        (
            ["collect", "--set", "action_repeat=1"],
            "action_repeat is an environment protocol setting: use --env action_repeat=1",
        ),
        (
            ["evaluate", "--policy", "scripted", "--set", "max_env_steps=500"],
            "max_env_steps is an environment protocol setting: use --env max_env_steps=500",
        ),
        (
            ["evaluate", "--policy", "scripted", "--set", "mppi_trust_radius=0.2"],
            "mppi_trust_radius is a planner setting: use --plan mppi_trust_radius=0.2",
        ),
        (
            ["evaluate", "--policy", "scripted", "--set", "latent_dim=3"],
            "latent_dim is an agent setting: use --set latent_dim=3 on pretrain or finetune",
        ),
        (
            ["collect", "--set", "frame_skip=3"],
            "--set is not an option of `dcwm collect` and 'frame_skip' is no setting; here --env",
        ),
        (
            ["collect", "--env", "latent_dim=3"],
            "latent_dim is an agent setting: use --set latent_dim=3 on pretrain or finetune",
        ),
        (
            ["evaluate", "--policy", "scripted", "--env", "iterations=2"],
            "iterations is a planner setting: use --plan iterations=2",
        ),
        (
            ["finetune", "--from-scratch", "--task", "mw/reach-v3", "--env", "gamma=0.9"],
            "gamma is an agent setting: use --set gamma=0.9",
        ),
        (
            ["finetune", "--from-scratch", "--task", "mw/reach-v3", "--set", "action_repeat=1"],
            "action_repeat is an environment protocol setting: use --env action_repeat=1",
        ),
        (
            ["finetune", "--from-scratch", "--task", "mw/reach-v3", "--plan", "iterations=2"],
            "iterations is a planner setting: use --set iterations=2 (while training, the planner is part of the "
            "agent)",
        ),
        (
            ["pretrain", "--dataset", "x.hdf5", "--env", "action_repeat=1"],
            "use --env action_repeat=1 on collect, finetune or evaluate (pretrain learns the protocol its datasets "
            "were collected with)",
        ),
        (
            ["pretrain", "--dataset", "x.hdf5", "--set", "max_env_steps=40"],
            "max_env_steps is an environment protocol setting",
        ),
        (
            ["evaluate", "--policy", "scripted", "--plan", "num_q=3"],
            "num_q is an agent setting: use --set num_q=3 on pretrain or finetune",
        ),
        (
            ["evaluate", "--policy", "scripted", "--plan", "action_repeat=1"],
            "action_repeat is an environment protocol setting: use --env",
        ),
        (["collect", "--plan", "iterations=2"], "--plan sets how a trained agent plans; it needs --policy agent:"),
    ],
)
def test_a_setting_given_to_the_wrong_flag_is_one_line_naming_the_right_one(tmp_path, args, fragment):
    assert_user_error(invoke(*args, "--out", str(tmp_path / "out")), fragment)
    assert not (tmp_path / "out").exists()


FIELD_OF = {
    "format": "formats",
    "dataset": "datasets",
    "set": "overrides",
    "env": "env",
    "plan": "planner",
    "logger": "loggers",
}
# how a sweep runs, and --set STAGE.KEY=VALUE: a sweep file's keys
SWEEP_ONLY = {
    "file",
    "out",
    "workers",
    "address",
    "set",
}


def test_no_option_writes_a_default_its_dataclass_holds():
    """Every option of a command with a settings dataclass defaults to None, "not given" (`given()`), so the
    dataclass holds each default once and a recipe or checkpoint can supply it; the other commands' options are
    switches (False) or required. A flag named like a field is that field."""
    import dataclasses

    from dcwm_pipeline.settings import CollectConfig, EvaluateConfig, FinetuneConfig, PretrainConfig
    from dcwm_pipeline.sweep.spec import SweepSpec

    classes = {
        "collect": CollectConfig,
        "pretrain": PretrainConfig,
        "finetune": FinetuneConfig,
        "evaluate": EvaluateConfig,
        "sweep": SweepSpec,
    }
    checked = 0
    for path, command in _commands(typer.main.get_command(app)):
        for param in command.params:
            if param.name == "help":
                continue
            where = (" ".join(path), param.name, param.default)
            if len(path) == 1 and path[0] in classes:
                assert param.default is None, where
                long = max(param.opts, key=len).lstrip("-").replace("-", "_")
                fields = {f.name for f in dataclasses.fields(classes[path[0]])}
                assert (
                    FIELD_OF.get(long, long) in fields or param.hidden or path == ("sweep",) and long in SWEEP_ONLY
                ), where
                checked += 1
            else:
                assert param.required or param.default in (None, False), where
    assert checked > 60


def test_checkpoint_flags_say_they_take_an_agent_on_the_hub():
    """The README's `--checkpoint hf://USER/NAME[@REV]`, said by --help too (its brackets not eaten as markup)."""
    for command, shown in (
        ("evaluate", "hf://USER/NAME[@REV]"),
        ("finetune", "hf://USER/NAME[@REV]"),
        ("sweep", "hf://USER/NAME[@REVISION]"),
    ):
        result = invoke(command, "--help", env={"COLUMNS": "400"})
        assert result.returncode == 0 and shown in result.stdout, command


def test_an_option_added_as_one_field_is_a_flag_with_its_help_default_and_conversion():
    """An option is declared once, on its settings field (`setting(…, help=…)`); cli/options.py makes the flag,
    its help with the default read from the class, and the value the command receives. A channel flag the command
    does not take is hidden and names the right one."""
    import dataclasses

    from dcwm_pipeline.cli.options import settings_command
    from typer.testing import CliRunner

    from dcwm_pipeline.config import Settings, setting

    @dataclasses.dataclass(frozen=True)
    class DemoConfig(Settings):
        frobs: int = setting(3, low=1, help="How many frobs")
        names: tuple[str, ...] = setting((), kind="csv", help="Comma-separated names")
        where: str | None = setting(
            None, kind="path", names=("--where", "-w"), help="A folder (default: {frobs} frobs in it)."
        )
        quiet: bool = setting(False, help="Say less.")
        internal: float = setting(0.5, low=0)  # no help: not a flag (a recipe's key)

    seen = []
    demo = typer.Typer()
    demo.command("demo")(settings_command(DemoConfig, "demo")(lambda given: seen.append(given)))
    runner = CliRunner()
    out = runner.invoke(demo, ["--help"], env={"COLUMNS": "200"}).stdout
    assert "How many frobs (default: 3)." in out and "A folder (default: 3 frobs in it)." in out
    assert "--where" in out and "-w" in out and "--quiet" in out and "--internal" not in out and "--set" not in out
    assert runner.invoke(demo, []).exit_code == 0 and seen.pop() == {}  # nothing given: the class holds every default
    result = runner.invoke(demo, ["--frobs", "5", "--names", "a, b", "-w", "x/y", "--quiet"])
    assert result.exit_code == 0 and seen.pop() == {"frobs": 5, "names": ("a", "b"), "where": "x/y", "quiet": True}
    wrong = runner.invoke(demo, ["--set", "latent_dim=8"])
    assert (
        wrong.exit_code == 2
        and "latent_dim is an agent setting: use --set latent_dim=8 on pretrain or finetune" in wrong.stderr
    )
