"""`dcwm sweep` on a real local Ray (2 CPUs): a tiny 2-task × 2-seed grid of every stage, a job killed mid-run,
re-runs, failures, the report, and the one-line errors of bad input."""

import json
import os
import re
import shutil
from pathlib import Path

import pytest
import ray
from conftest import assert_user_error, invoke, run

from dcwm_pipeline.errors import DcwmError
from dcwm_pipeline.sweep.jobs import TEST_KILL_ENV, run_job
from dcwm_pipeline.sweep.report import build_report, iqm, write_report
from dcwm_pipeline.sweep.runner import blind_nodes, run_sequential, run_sweep
from dcwm_pipeline.sweep.spec import STAGES, build_spec, job_options, load_spec, plan, resolve_tasks
from dcwm_pipeline.sweep.transfer import FILES_KEY, unpack

TINY = {
    "tasks": ["mw/reach-v3", "mw/push-v3"],
    "seeds": [0, 1],
    "preset": "tiny",
    "retries": 2,
    "collect": {"episodes": 2},
    "pretrain": {"steps": 10, "prior_steps": 5},
    "finetune": {"steps": 200, "eval_every": 200, "eval_episodes": 1, "checkpoint_every": 200},
    "evaluate": {"episodes": 1, "baselines": False},
}
KILLED = "mw/push-v3/1/pretrain"


@pytest.fixture(scope="module")
def ray_session():
    ray.init(address="local", num_cpus=2, include_dashboard=False, log_to_driver=False, logging_level="ERROR")
    yield
    ray.shutdown()


@pytest.fixture(scope="module")
def grid(ray_session, tmp_path_factory):
    """The tiny grid on Ray; one job's worker dies (os._exit) at its first update, once."""
    root = tmp_path_factory.mktemp("sweep")
    marker = root / "killed-once"
    os.environ[TEST_KILL_ENV] = f"{KILLED}:{marker}"
    try:
        result = run_sweep(build_spec(TINY), root / "ray", workers=2)
    finally:
        del os.environ[TEST_KILL_ENV]
    return root, result, marker


def _comparable(record: dict) -> dict:
    """A job's results without what names its folder."""
    res = dict(record["result"])
    for key in ("run_dir", "checkpoint", "datasets", "sources"):
        res.pop(key, None)
    return res


def test_sweep_results_equal_the_same_jobs_run_one_by_one(grid, tmp_path):
    root, result, _ = grid
    assert [j.state for j in result.jobs] == ["done"] * 16, [(j.job.key, j.state, j.error) for j in result.jobs]
    alone = run_sequential(build_spec(TINY), tmp_path / "seq")
    assert [j.state for j in alone.jobs] == ["done"] * 16
    for a, b in zip(result.jobs, alone.jobs):
        assert a.job == b.job and _comparable(a.record) == _comparable(b.record), a.job.key
    for task in ("mw/reach-v3", "mw/push-v3"):
        for seed in (0, 1):
            weights = [
                (d / task / str(seed) / "finetune" / "checkpoints" / "last" / "model.safetensors").read_bytes()
                for d in (root / "ray", tmp_path / "seq")
            ]
            assert weights[0] == weights[1]
    ev = json.loads((root / "ray" / "mw/reach-v3/0/evaluate/eval_info.json").read_text())  # the stage's own run layout
    assert ev["task"] == "mw/reach-v3" and ev["protocol"]["online_env_steps"] == 200


def test_a_job_killed_mid_run_is_retried_and_the_sweep_finishes(grid):
    root, result, marker = grid
    assert marker.exists()  # the hook did kill the worker once
    job_dir = root / "ray" / KILLED
    log = (job_dir / "log.txt").read_text()
    assert log.count("==== ") == 2 and "done in" in log  # two attempts, one log; the second finished
    assert json.loads((job_dir / "done").read_text())["result"]["steps"] == 10
    assert all(j.state == "done" for j in result.jobs)


def test_a_rerun_skips_done_jobs_and_redoes_only_unfinished_ones(grid):
    root, _, _ = grid
    out = root / "ray"
    stamps = {p: p.stat().st_mtime_ns for p in out.glob("*/*/*/*/done")}
    again = run_sweep(build_spec(TINY), out, workers=2)
    assert [j.state for j in again.jobs] == ["skipped"] * 16
    assert {p: p.stat().st_mtime_ns for p in stamps} == stamps
    (out / "mw/push-v3/1/evaluate/done").unlink()  # as if the sweep was killed during that job
    third = run_sweep(build_spec(TINY), out, workers=2)
    assert [j.job.key for j in third.jobs if j.state == "done"] == ["mw/push-v3/1/evaluate"]
    assert third.count("skipped") == 15


def test_every_node_of_the_cluster_sees_the_sweep_folder(ray_session, tmp_path):
    assert blind_nodes(tmp_path) == []  # one node here; the probe file is gone again
    assert list(tmp_path.iterdir()) == []


@pytest.mark.slow
def test_without_shared_storage_each_job_gets_its_upstream_folders_from_the_record(tmp_path):
    """Each job runs where none of the earlier jobs' files are (the folder deleted), from the records alone."""
    spec = build_spec({**TINY, "tasks": ["mw/reach-v3"], "seeds": [0], "stages": ["collect", "pretrain", "finetune"]})
    out = tmp_path / "node"
    record = None
    for job, up in plan(spec, out):
        record = run_job(str(out), job, job_options(spec, job, up), record, ship=True)
        shutil.rmtree(out)  # the next job's node has nothing
    assert record["result"]["env_steps"] == 200
    written = unpack(record[FILES_KEY])  # the driver writes the whole chain into the sweep folder
    assert sorted(p.name for p in written) == ["collect", "finetune", "pretrain"]
    assert all((p / "done").is_file() for p in written)
    assert (out / "mw/reach-v3/0/finetune/checkpoints/last/model.safetensors").is_file()


def test_report_has_a_row_per_task_the_mean_with_ci_and_iqm_a_csv_and_a_plot(grid):
    root, _, _ = grid
    report = write_report(build_report(root / "ray"))
    # 0: the pretrained agent
    assert [r["task"] for r in report.rows] == ["mw/push-v3", "mw/reach-v3"] and report.eval_steps == [
        0,
        200,
    ]
    assert all(r["seeds"] == 2 and "return@200" in r and r["minutes"] > 0 for r in report.rows)
    lo, hi = report.ci95["success_any"]
    assert (
        0 <= lo <= report.mean["success_any"] <= hi <= 1 and 0 <= report.iqm["success_any"] <= 1 and not report.missing
    )
    assert (root / "ray" / "report" / "summary.csv").read_text().count("\n") == 4  # header, 2 tasks, mean
    assert (root / "ray" / "report" / "report.png").stat().st_size > 1000
    res = run("sweep", "report", root / "ray")
    assert res.returncode == 0 and "mw/reach-v3" in res.stdout and "IQM" in res.stdout, res.stderr


@pytest.mark.slow
def test_a_failing_job_is_retried_then_reported_in_one_line_and_the_rest_goes_on(tmp_path):
    res = run(
        "sweep",
        "--tasks",
        "mw/reach-v3,dmc/cartpole-swingup",
        "--stages",
        "collect",
        "--set",
        "collect.episodes=1",
        "--retries",
        1,
        "--workers",
        2,
        "--out",
        tmp_path / "sw",
    )
    assert res.returncode == 1, res.stdout + res.stderr
    assert "Traceback" not in res.stdout + res.stderr
    line = next(x for x in res.stdout.splitlines() if x.startswith("failed dmc/cartpole-swingup/0/collect:"))
    assert "scripted policy exists only for MetaWorld" in line and "log.txt" in line
    log = (tmp_path / "sw" / "dmc/cartpole-swingup/0/collect/log.txt").read_text()
    assert log.count("==== ") == 2 and "DcwmError" in log  # retried once, each attempt's traceback in the log
    assert (tmp_path / "sw" / "mw/reach-v3/0/collect/done").exists()


def test_a_sweep_runs_its_arms_on_the_users_own_datasets(tmp_path, small_datasets):
    """collect.dataset: the user's own files (one per task and seed) in place of rollouts, checked before any job."""
    logs = tmp_path / "logs"
    logs.mkdir()
    shutil.copy(small_datasets["hdf5"], logs / "reach-v3_0.hdf5")
    sets = {
        "tasks": "mw/reach-v3",
        "seeds": "0",
        "stages": "collect,pretrain",
        "preset": "tiny",
        "collect.dataset": str(logs / "{task}_{seed}.hdf5"),
        "pretrain.steps": 5,
        "pretrain.prior_steps": 2,
    }
    run = run_sequential(load_spec(None, sets), tmp_path / "sw")
    assert [j.state for j in run.jobs] == ["done", "done"], [j.error for j in run.jobs]
    collected = run.jobs[0].record["result"]
    assert collected["datasets"] == [str(logs / "reach-v3_0.hdf5")] and collected["sources"][0]["episodes"] == 3
    assert not list((tmp_path / "sw" / "mw/reach-v3/0/collect").glob("*.hdf5"))  # handed on, not copied
    trained = json.loads((tmp_path / "sw" / "mw/reach-v3/0/pretrain/checkpoints/last/state.json").read_text())
    assert [d["episodes"] for d in trained["datasets"]] == [3]

    shutil.copy(small_datasets["hdf5"], logs / "push-v3_0.hdf5")  # reach episodes under push's name
    for given, message in (
        ({"seeds": "0,1"}, f"collect dataset for mw/reach-v3 seed 1: {logs / 'reach-v3_1.hdf5'} not found"),
        ({"tasks": "mw/push-v3"}, "holds mw/reach-v3 episodes"),
        ({"collect.episodes": 5}, "a collect source with a dataset rolls nothing out: episodes"),
    ):
        with pytest.raises(DcwmError, match=re.escape(message)):
            load_spec(None, {**sets, **given})
    assert_user_error(
        invoke(
            "sweep",
            "--tasks",
            "mw/reach-v3",
            "--seeds",
            "0,1",
            "--set",
            f"collect.dataset={logs}/{{task}}_{{seed}}.hdf5",
            "--out",
            tmp_path / "sw2",
        ),
        "seed 1: ",
    )
    assert not (tmp_path / "sw2").exists()


def test_bad_input_fails_fast_with_one_line_before_anything_starts(tmp_path):
    out = tmp_path / "sw"
    assert_user_error(invoke("sweep", "--tasks", "mw/reach-v3,mw/nope-v3", "--out", out), "unknown task 'mw/nope-v3'")
    assert_user_error(
        invoke("sweep", "--tasks", "mw/reach-v3", "--set", "pretrain.stepz=5", "--out", out),
        "unknown pretrain option(s) stepz",
    )
    assert not out.exists()
    bad = {
        "unknown task or task set 'mt11'": {"tasks": ["mt11"]},
        "set by the sweep": {"finetune": {"seed": 5}},
        "needs collect": {"stages": ["pretrain"]},
        "seeds must be integers": {"seeds": "0,x"},
        "unknown config key(s) explore_epsiodes for AgentConfig": {"finetune": {"overrides": {"explore_epsiodes": 3}}},
        "the same dataset name 'reach-v3_scripted'": {"collect": {"sources": [{}, {"seed_offset": 5}]}},
        "unknown sweep key(s) bogus": {"bogus": 1},
    }
    for message, values in bad.items():
        with pytest.raises(DcwmError, match=re.escape(message)):
            build_spec({"tasks": ["mw/reach-v3"], **values})
    with pytest.raises(DcwmError, match="config file not found"):
        load_spec(tmp_path / "missing.yaml", {})


def test_task_sets_are_metaworlds_own():
    import metaworld

    assert resolve_tasks(["mt10"]) == tuple(f"mw/{t}" for t in metaworld.env_dict.MT10_V3)
    assert len(resolve_tasks(["all"])) == 50 and len(resolve_tasks(["ml45-train"])) == 45
    assert resolve_tasks(["ml45-test", "mw/reach", "mw/reach-v3"])[-1] == "mw/reach-v3"  # once, canonical
    assert iqm([0, 0, 1, 1, 1, 1, 1, 10]) == 1.0


def test_the_offline_to_online_sweep_file_is_the_benchmarks_protocol():
    path = Path(__file__).resolve().parent.parent / "configs" / "sweep" / "offline-to-online.yaml"
    spec = load_spec(path, {})
    assert len(spec.tasks) == 8 and spec.stages == STAGES and "mw/assembly-v3" in spec.tasks
    sources = spec.collect.source_configs("mw/push-v3", 2)
    assert [(s["episodes"], s["seed"], s.get("noise", 0.0), s["policy"]) for s in sources] == [
        (50, 200_000, 0.0, "scripted"),
        (50, 201_000, 0.3, "scripted"),
    ]


@pytest.mark.parametrize(
    "regime, sources",
    [
        ("expert", [(50, 0.0, 0.0), (50, 0.3, 0.0)]),  # (episodes, σ, ε)
        ("weak", [(10, 0.0, 0.0), (90, 1.0, 0.3)]),
        ("demos", [(5, 0.0, 0.0)]),
    ],
)
def test_the_data_regimes_differ_only_in_what_they_collect(regime, sources):
    root = Path(__file__).resolve().parent.parent / "configs" / "sweep"
    spec, ref = (
        load_spec(root / f"{regime}.yaml", {"arms": "ablation"}),
        load_spec(root / "expert.yaml", {"arms": "ablation"}),
    )
    got = spec.collect.source_configs("mw/push-v3", 1)
    assert [(s["episodes"], s.get("noise", 0.0), s.get("epsilon", 0.0)) for s in got] == sources
    assert all(s["policy"] == "scripted" and s["seed"] >= 100_000 for s in got)
    assert (spec.tasks, spec.stages, spec.pretrain, spec.finetune, spec.evaluate, spec.arms) == (
        ref.tasks,
        ref.stages,
        ref.pretrain,
        ref.finetune,
        ref.evaluate,
        ref.arms,
    )


ARMS_TINY = {
    **TINY,
    "tasks": ["mw/reach-v3"],
    "seeds": [0],
    "arms": "ablation",
    "finetune": {"steps": 200, "eval_every": 200, "eval_episodes": 1, "checkpoint_every": 200},
    "evaluate": {"episodes": 1},
}


@pytest.mark.slow
def test_arms_share_collect_and_pretrain_and_start_where_they_say(tmp_path):
    spec = build_spec(ARMS_TINY)
    jobs = {job.key: (up.key if up else None, job_options(spec, job, up)) for job, up in plan(spec, tmp_path)}
    k = "mw/reach-v3/0/"
    # after the finetune it evaluates, whatever the arms' order
    assert list(jobs) == [
        k + s
        for s in (
            "collect",
            "pretrain",
            "finetune",
            "evaluate",
            "evaluate-offline",
            "finetune-prior-only",
            "evaluate-prior-only",
            "finetune-scratch",
            "evaluate-scratch",
            "evaluate-default-policy",
        )
    ]
    # the default arm's own fine-tuned agent, acting with its prior policy: no fine-tune of its own
    assert jobs[k + "evaluate-default-policy"] == (
        k + "finetune",
        {"episodes": 1, "mode": "policy", "baselines": False},
    )
    assert jobs[k + "evaluate-offline"][0] == k + "pretrain"  # the pretrained agent, before any online step
    assert jobs[k + "finetune-prior-only"] == (k + "pretrain", {**ARMS_TINY["finetune"], "act": "policy"})
    assert jobs[k + "evaluate-prior-only"] == (
        k + "finetune-prior-only",
        {"episodes": 1, "mode": "policy", "baselines": False},
    )
    assert jobs[k + "finetune-scratch"] == (None, {"preset": "tiny", **ARMS_TINY["finetune"], "recipe": "paper"})
    assert jobs[k + "evaluate-scratch"][0] == k + "finetune-scratch"
    # the default arm's jobs are those of a sweep without arms: a grid run before keeps its results
    plain_spec = build_spec({**ARMS_TINY, "arms": None})
    assert [(j.key, job_options(plain_spec, j, u)) for j, u in plan(plain_spec, tmp_path)] == [
        (key, jobs[key][1]) for key in (k + "collect", k + "pretrain", k + "finetune", k + "evaluate")
    ]
    own = build_spec(
        {**ARMS_TINY, "arms": {"default": None, "wide": {"finetune": {"overrides": {"mppi_trust_radius": 0.2}}}}}
    )
    assert [a.name for a in own.arms] == ["default", "wide"] and own.arm("wide").finetune_options["overrides"] == {
        "mppi_trust_radius": 0.2
    }
    bc = build_spec({**ARMS_TINY, "arms": ["bc"]})  # behaviour cloning alone: the pretrained agent's prior policy
    assert [(j.key, u.key if u else None, job_options(bc, j, u)) for j, u in plan(bc, tmp_path)][2:] == [
        (k + "evaluate-bc", k + "pretrain", {"episodes": 1, "mode": "policy", "baselines": False})
    ]
    # an arm run on its own, later, on the grid's folder: the shared collect and pretrain plan as before
    alone = build_spec({**ARMS_TINY, "arms": ["prior-only"]})
    assert [(j.key, u.key if u else None) for j, u in plan(alone, tmp_path)] == [
        (k + "collect", None),
        (k + "pretrain", k + "collect"),
        (k + "finetune-prior-only", k + "pretrain"),
        (k + "evaluate-prior-only", k + "finetune-prior-only"),
    ]


@pytest.mark.parametrize(
    "arms, message",
    [
        ("nope", "unknown arm 'nope'"),
        ({"x": {"finetune": False, "from_scratch": True}}, "from_scratch needs a finetune"),
        ({"x": {"evalute": {}}}, "unknown key(s) evalute"),
        ({"x": None}, "arm 'x' is not built in"),
        ({"bad/name": {}}, "letters, digits"),
        ({"default": None, "x": {"finetune": {"act": "plan"}}}, "arm x: --act must be"),
        ({"default": None, "x": {"evaluate": {"mode": "mppi", "bogus": 1}}}, "arm x: unknown evaluate option(s) bogus"),
        ({"x": {"agent_of": "x"}}, "agent_of names another arm"),
        ({"default": None, "x": {"agent_of": "default", "finetune": {}}}, "agent_of names another arm"),
        (
            ["default-policy"],
            "arm default-policy evaluates arm default's fine-tuned agent: run that arm too (--arms "
            "default,default-policy)",
        ),
        # offline fine-tunes nothing
        (
            {"offline": None, "x": {"agent_of": "offline"}},
            "arm x evaluates arm offline's fine-tuned agent",
        ),
    ],
)
def test_bad_arms_are_one_line_errors_before_anything_runs(arms, message):
    with pytest.raises(DcwmError, match=re.escape(message)):
        build_spec({**ARMS_TINY, "arms": arms})


@pytest.mark.slow
def test_an_ablation_sweep_reports_every_arm_with_rliable_aggregates(tmp_path):
    out = tmp_path / "arms"
    res = run(
        "sweep",
        "--file",
        _yaml(tmp_path, {**ARMS_TINY, "arms": None}),
        "--arms",
        "default-policy,default,offline,prior-only,scratch,bc",
        "--workers",
        2,
        "--out",
        out,
    )
    assert res.returncode == 0, res.stderr
    assert "P(default > arm)" in res.stdout and "bc" in res.stdout
    ev = json.loads((out / "mw/reach-v3/0/evaluate-prior-only/eval_info.json").read_text())
    assert ev["mode"] == "policy" and ev["protocol"]["online_env_steps"] == 200
    offline = json.loads((out / "mw/reach-v3/0/evaluate-offline/eval_info.json").read_text())
    assert offline["protocol"]["online_env_steps"] == 0 and "prior policy" in offline["baselines"]
    report = build_report(out)
    a = report.arms
    assert (
        a.names == ["bc", "offline", "prior-only", "default", "default-policy", "scratch", "expert"]
        and not report.missing
    )
    # the default's agent, no plans
    own = json.loads((out / "mw/reach-v3/0/evaluate-default-policy/eval_info.json").read_text())
    assert own["mode"] == "policy" and own["checkpoint"] == str(out / "mw/reach-v3/0/finetune")
    assert own["protocol"]["online_env_steps"] == 200 and not (out / "mw/reach-v3/0/finetune-default-policy").exists()
    prior = offline["baselines"]["prior policy"]  # the offline arm's baseline is what the bc arm measures on its own
    bc = json.loads((out / "mw/reach-v3/0/evaluate-bc/eval_info.json").read_text())
    assert bc["mode"] == "policy" and not bc["baselines"] and bc["aggregate"]["return_mean"] == prior["return_mean"]
    assert a.rows[0]["bc.success_any"] == prior["success_any"] and a.rows[0]["bc.final_return"] == prior["return_mean"]
    assert a.rows[0]["expert.success_any"] == 1.0  # the scripted expert reaches on reach
    assert set(a.improvement) == {
        f"{n}.{m}" for n in a.names if n != "default" for m in ("success_any", "success_final", "final_return")
    }
    assert all(0 <= v <= 1 for v in a.improvement.values())
    rows = (out / "report" / "arms.csv").read_text().splitlines()
    assert rows[0].startswith("task,bc.success_any") and [r.split(",")[0] for r in rows[1:]] == [
        "mw/reach-v3",
        "mean",
        "iqm",
        "P(default > arm)",
    ]


def test_the_probability_of_improvement_compares_two_arms_on_the_runs_both_have():
    """The default on three seeds against an arm on one: P(default > arm) is seed 0's, not seed 0's against all
    three."""
    from dcwm_pipeline.sweep.report import SeedResult, arm_table

    def run(task: str, seed: int, arm: str, success: float) -> SeedResult:
        return SeedResult(task, seed, arm, success, success, 100 * success)

    tasks = ["mw/push-v3", "mw/hammer-v3"]
    seeds = [run(t, 0, "prior-only", 0.5) for t in tasks] + [run(t, 0, "default", 0.4) for t in tasks]
    seeds += [run(t, s, "default", 1.0) for t in tasks for s in (1, 2)]  # seeds the other arm was never run on
    a = arm_table(seeds, tasks)
    assert a.improvement["prior-only.success_any"] == 0.0  # seed 0: 0.4 < 0.5 on both tasks; pooled it would be 2/3
    # each arm's own runs
    assert a.mean["default.success_any"] == pytest.approx(0.8) and a.mean["prior-only.success_any"] == 0.5


def _yaml(tmp_path: Path, values: dict) -> Path:
    import yaml

    path = tmp_path / "sweep.yaml"
    path.write_text(yaml.safe_dump({k: v for k, v in values.items() if v is not None}))
    return path


def test_fifty_tasks_are_tabled_furthest_below_the_expert_first_and_drawn_a_row_each(tmp_path):
    """The report over many tasks stays readable: the arms table sorted by the default's gap to the scripted
    expert, and tasks.png one row per task (its height grows with the tasks)."""
    from PIL import Image

    from dcwm_pipeline.sweep.report import SeedResult, SweepReport, arm_table, plot_tasks

    def report(n: int) -> SweepReport:
        tasks = [f"mw/task{i:02d}-v3" for i in range(n)]
        seeds = [
            SeedResult(t, 0, arm, v, v / 2, 100 * v)
            for i, t in enumerate(tasks)
            for arm, v in (("bc", 0.3), ("default", i / n), ("expert", 1.0))
        ]
        return SweepReport(tmp_path, seeds, [], {}, {}, {}, [], [], arms=arm_table(seeds, tasks))

    fifty = report(50)
    assert [r["task"] for r in fifty.arms.rows[:2]] == ["mw/task00-v3", "mw/task01-v3"]  # the default furthest below
    assert fifty.arms.rows[-1]["task"] == "mw/task49-v3"
    assert fifty.arms.mean["default.success_any"] == pytest.approx(0.49)
    small, large = plot_tasks(report(4), tmp_path / "four.png"), plot_tasks(fifty, tmp_path / "fifty.png")
    assert Image.open(large).height > 5 * Image.open(small).height
    assert plot_tasks(report(1), tmp_path / "one.png") is None


@pytest.mark.parametrize(
    "name", sorted(p.stem for p in (Path(__file__).parent.parent / "configs" / "sweep").glob("*.yaml"))
)
def test_every_sweep_file_builds_its_grid(name):
    """Each shipped sweep file is a valid grid (its keys real, its tasks known); mt50's is fifty tasks' collections,
    one multi-task pretrain and fifty fine-tunes."""
    import collections

    import yaml

    from dcwm_pipeline.config import CONFIGS_DIR

    spec = build_spec(yaml.safe_load((CONFIGS_DIR / "sweep" / f"{name}.yaml").read_text()), Path("/nonexistent/out"))
    stages = collections.Counter(job.stage for job, _ in plan(spec, None))
    assert stages and set(stages) <= {"collect", "pretrain", "finetune", "evaluate"}
    if name == "mt50":
        assert stages == {"collect": 50, "pretrain": 1, "finetune": 50, "evaluate": 50}
