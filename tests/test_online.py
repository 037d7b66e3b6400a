"""The whole pipeline end to end on a tiny budget, `dcwm evaluate`'s outputs, and finetune's resume after SIGKILL."""

import csv
import json
import os
import signal
import subprocess
import sys
import time

import pytest
from conftest import DCWM, assert_user_error, invoke, run

from dcwm_pipeline.agent.checkpoint import read_checkpoint_info
from dcwm_pipeline.data import open_dataset
from dcwm_pipeline.data.video import read_frame_count


def test_tiny_pipeline_collect_pretrain_finetune_evaluate(pretrained, tmp_path):
    ft = run(
        "finetune",
        "--checkpoint",
        pretrained / "pre",
        "--task",
        "mw/reach-v3",
        "--steps",
        400,
        "--eval-every",
        400,
        "--eval-episodes",
        1,
        "--checkpoint-every",
        200,
        "--out",
        tmp_path / "ft",
        "--record",
        tmp_path / "online.mcap",
    )
    assert ft.returncode == 0, ft.stderr
    rows = list(csv.DictReader(open(tmp_path / "ft" / "metrics.csv")))
    assert [int(r["env_step"]) for r in rows] == [0, 200, 400] and rows[-1]["eval_success_any"] != ""
    # the pretrained agent, before any online step
    assert rows[0]["eval_success_any"] != "" and rows[0]["episode"] == "0"
    info = read_checkpoint_info(tmp_path / "ft")
    assert info.step == 400 and info.extra["episode"] == 2 and info.datasets[0]["episodes"] == 2
    cfg = info.config
    # the checkpoint keeps its recipe
    assert cfg.recipe == "offline-to-online" and cfg.planner.mppi_trust_radius == 0.05
    with open_dataset(tmp_path / "online.mcap") as rec:
        assert len(rec) == 2 and rec.metadata.policy["policy"] == "dcwm-finetune"
        online_seeds = [rec.episode(i).info["seed"] for i in range(len(rec))]
    with open_dataset(pretrained / "data" / "reach-v3_scripted.hdf5") as data:
        data_seeds = [data.episode(i).info["seed"] for i in range(len(data))]
    assert online_seeds == [2**31, 2**31 + 1] and data_seeds == [0, 1]  # online initial states are not the data's

    ev = run(
        "evaluate",
        "--checkpoint",
        tmp_path / "ft",
        "--task",
        "mw/reach-v3",
        "--episodes",
        2,
        "--seed",
        5,
        "--mode",
        "mppi",
        "--videos",
        1,
        "--camera",
        "corner2",
        "--video-size",
        64,
        "--out",
        tmp_path / "eval",
    )
    assert ev.returncode == 0, ev.stderr
    data = json.loads((tmp_path / "eval" / "eval_info.json").read_text())
    assert set(data) >= {"task", "mode", "protocol", "episodes", "aggregate", "agent", "baselines"}
    assert (
        data["agent"]["recipe"] == "offline-to-online"
        and data["agent"]["planner"]["mppi_trust_radius"] == cfg.planner.mppi_trust_radius
    )
    assert set(data["baselines"]) == {"prior policy", "scripted expert"}  # on the same seeds
    assert (
        data["baselines"]["scripted expert"]["episodes"] == 2
        and data["baselines"]["scripted expert"]["success_any"] == 1.0
    )
    assert "same seeds, scripted expert: success_any 100%" in ev.stdout
    assert data["task"] == "mw/reach-v3" and data["mode"] == "mppi"
    assert data["protocol"]["action_repeat"] == 2 and data["protocol"]["max_env_steps"] == 200
    assert [e["seed"] for e in data["episodes"]] == [5, 6]
    for e in data["episodes"]:
        assert set(e) == {"seed", "success_any", "success_final", "return", "length", "video"} and e["length"] == 100
    agg = data["aggregate"]
    assert set(agg) == {"success_any", "success_final", "return_mean", "return_std", "success_any_ci95", "episodes"}
    assert (
        0 <= agg["success_any_ci95"][0] <= agg["success_any"] <= agg["success_any_ci95"][1] <= 1
        and agg["episodes"] == 2
    )
    video = tmp_path / "eval" / data["episodes"][0]["video"]
    assert data["episodes"][1]["video"] is None and read_frame_count(video) == 101
    for plot in ("success_per_task.png", "vs_published.png", "learning_curve.png", "training_curves.png"):
        assert (tmp_path / "eval" / "plots" / plot).stat().st_size > 1000
    assert len(list(csv.DictReader(open(tmp_path / "eval" / "metrics.csv")))) == 2


def test_evaluate_with_other_planner_settings_records_them(pretrained, tmp_path):
    ev = run(
        "evaluate",
        "--checkpoint",
        pretrained / "pre",
        "--episodes",
        1,
        "--plan",
        "mppi_trust_radius=0.2",
        "--plan",
        "mppi_mean_init=policy",
        "--no-baselines",
        "--out",
        tmp_path / "eval",
    )
    assert ev.returncode == 0, ev.stderr
    data = json.loads((tmp_path / "eval" / "eval_info.json").read_text())
    assert (
        data["planner"] == {"mppi_trust_radius": 0.2, "mppi_mean_init": "policy"} and data["aggregate"]["episodes"] == 1
    )
    assert data["task"] == "mw/reach-v3" and data["baselines"] == {}  # the checkpoint's task by default
    assert data["episodes"][0]["seed"] == 10_000_000  # never a seed `collect` gives data by default


def test_batched_evaluation_gives_the_episodes_of_one_at_a_time(pretrained, tmp_path):
    """--batch-envs plans several episodes in one batch; the episodes (and the prior-policy baseline) are the same, to
    float rounding (fp32 here; bf16 matmul kernels differ with the batch's size, and returns by ~1e-4)."""
    results = []
    for k in (1, 3):
        ev = run(
            "evaluate",
            "--checkpoint",
            pretrained / "pre",
            "--episodes",
            4,
            "--videos",
            1,
            "--video-size",
            32,
            "--batch-envs",
            k,
            "--env",
            "max_env_steps=40",
            "--plan",
            "plan_precision=float32",
            "--out",
            tmp_path / f"b{k}",
        )
        assert ev.returncode == 0, ev.stderr
        data = json.loads((tmp_path / f"b{k}" / "eval_info.json").read_text())
        results.append(
            (
                [{key: e[key] for key in ("seed", "return", "length", "success_any")} for e in data["episodes"]],
                data["baselines"]["prior policy"],
            )
        )
    (one, prior_one), (three, prior_three) = results
    assert [e["seed"] for e in one] == [10_000_000 + i for i in range(4)]
    for a, b in zip(one, three):
        assert a["seed"] == b["seed"] and a["length"] == b["length"] == 20
        assert a["return"] == pytest.approx(b["return"], rel=1e-5)
    assert prior_one["return_mean"] == pytest.approx(prior_three["return_mean"], rel=1e-4)


def test_reference_policies_evaluate_and_scripted_succeeds(tmp_path):
    ev = run("evaluate", "--policy", "scripted", "--task", "mw/reach-v3", "--episodes", 3, "--out", tmp_path / "ref")
    assert ev.returncode == 0, ev.stderr
    assert json.loads((tmp_path / "ref" / "eval_info.json").read_text())["aggregate"]["success_any"] == 1.0


def test_finetune_killed_resumes_from_its_checkpoint_with_its_buffer(pretrained, tmp_path):
    args = [
        "finetune",
        "--checkpoint",
        pretrained / "pre",
        "--task",
        "mw/reach-v3",
        "--eval-every",
        100000,
        "--checkpoint-every",
        200,
        "--out",
        tmp_path / "ft",
    ]
    proc = subprocess.Popen(
        [*DCWM, *map(str, args), "--steps", "100000"], stdout=subprocess.DEVNULL, stderr=subprocess.PIPE
    )
    last = tmp_path / "ft" / "checkpoints" / "last"
    deadline = time.time() + 300
    while time.time() < deadline and not (last.exists() and int(last.resolve().name) >= 400):
        assert proc.poll() is None, proc.stderr.read().decode()
        time.sleep(0.1)
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    killed_at = int(last.resolve().name)
    assert killed_at >= 400
    assert len(read_checkpoint_info(last).replay_arrays()["lengths"]) == killed_at // 200
    resumed = run(*args, "--steps", killed_at + 400, "--resume")
    assert resumed.returncode == 0, resumed.stderr
    rows = list(csv.DictReader(open(tmp_path / "ft" / "metrics.csv")))
    # 0: evaluated once, not on resume
    assert [int(r["env_step"]) for r in rows] == [
        0,
        *range(200, killed_at + 401, 200),
    ]
    info = read_checkpoint_info(tmp_path / "ft")
    assert info.step == killed_at + 400 and info.extra["episode"] == (killed_at + 400) // 200
    assert len(read_checkpoint_info(tmp_path / "ft").replay_arrays()["lengths"]) == (killed_at + 400) // 200
    # the run belongs to finetune: pretrain's --resume is refused before it writes anything
    before = sorted((p.name, p.stat().st_mtime) for p in (tmp_path / "ft").rglob("*"))
    assert_user_error(
        invoke(
            "pretrain",
            "--dataset",
            pretrained / "data" / "reach-v3_scripted.hdf5",
            "--preset",
            "tiny",
            "--steps",
            30,
            "--resume",
            "--out",
            tmp_path / "ft",
        ),
        f"{tmp_path / 'ft'} is a finetune run: `dcwm pretrain --resume` continues pretrain runs only",
    )
    assert sorted((p.name, p.stat().st_mtime) for p in (tmp_path / "ft").rglob("*")) == before


def test_bad_evaluate_and_finetune_input(pretrained, tmp_path):
    ckpt = pretrained / "pre"
    assert_user_error(
        invoke("evaluate", "--checkpoint", tmp_path / "missing", "--out", tmp_path / "a"), "checkpoint not found"
    )
    assert_user_error(
        invoke("evaluate", "--checkpoint", ckpt, "--task", "dmc/cartpole-swingup", "--out", tmp_path / "b"),
        "do not fit dmc/cartpole-swingup",
    )
    assert_user_error(
        invoke(
            "evaluate",
            "--checkpoint",
            ckpt,
            "--videos",
            1,
            "--camera",
            "nope",
            "--episodes",
            1,
            "--out",
            tmp_path / "c",
        ),
        "unknown camera 'nope'",
    )
    assert_user_error(
        invoke("evaluate", "--checkpoint", ckpt, "--videos", 3, "--episodes", 2, "--out", tmp_path / "d"),
        "--videos 3 must be between 0 and --episodes 2",
    )
    assert_user_error(invoke("evaluate", "--out", tmp_path / "e"), "either --checkpoint or --policy")
    assert_user_error(
        invoke("evaluate", "--checkpoint", ckpt, "--plan", "num_q=3", "--out", tmp_path / "h"),
        "num_q is an agent setting: use --set num_q=3 on pretrain or finetune",
    )
    assert_user_error(
        invoke("evaluate", "--checkpoint", ckpt, "--plan", "mppi_trust_radius=-1", "--out", tmp_path / "i"),
        "mppi_trust_radius must be > 0",
    )
    assert_user_error(
        invoke("evaluate", "--policy", "scripted", "--plan", "iterations=2", "--out", tmp_path / "j"),
        "needs --checkpoint",
    )
    assert_user_error(
        invoke("finetune", "--checkpoint", ckpt, "--task", "dmc/cartpole-swingup", "--out", tmp_path / "f"),
        "do not fit",
    )
    assert_user_error(
        invoke("finetune", "--task", "mw/reach-v3", "--out", tmp_path / "g"),
        "--checkpoint RUN_OR_CKPT or --from-scratch",
    )
    assert_user_error(
        invoke("finetune", "--checkpoint", ckpt, "--recipe", "paper", "--out", tmp_path / "k"),
        "was pretrained with the 'offline-to-online' recipe",
    )
    assert_user_error(invoke("finetune", "--from-scratch", "--out", tmp_path / "l"), "--from-scratch needs --task")
    assert_user_error(
        invoke("finetune", "--from-scratch", "--task", "mw/reach-v3", "--recipe", "nope", "--out", tmp_path / "m"),
        "unknown recipe 'nope'",
    )
    assert_user_error(
        invoke("finetune", "--checkpoint", ckpt, "--set", "latent_dimm=8", "--out", tmp_path / "n"),
        "unknown config key(s) latent_dimm",
    )
    assert not any((tmp_path / k).exists() for k in "fgklmn")  # refused before a run folder is made


def test_a_widening_trust_region_is_kept_in_checkpoints_and_resumes(pretrained, tmp_path):
    args = [
        "finetune",
        "--checkpoint",
        pretrained / "pre",
        "--eval-every",
        600,
        "--eval-episodes",
        1,
        "--checkpoint-every",
        200,
        "--set",
        "trust_radius_end=0.2",
        "--set",
        "explore_episodes=4",
        "--out",
        tmp_path / "ft",
    ]
    assert run(*args, "--steps", 400).returncode == 0
    assert read_checkpoint_info(tmp_path / "ft").config.planner.mppi_trust_radius == pytest.approx(0.05 + 0.15 * 1 / 4)
    resumed = run(*args, "--steps", 600, "--resume")
    assert resumed.returncode == 0, resumed.stderr
    assert read_checkpoint_info(tmp_path / "ft").config.planner.mppi_trust_radius == pytest.approx(0.05 + 0.15 * 2 / 4)


@pytest.mark.slow
def test_from_scratch_starts_with_random_seed_episodes_then_learns(tmp_path):
    res = run(
        "finetune",
        "--from-scratch",
        "--preset",
        "tiny",
        "--task",
        "mw/reach-v3",
        "--steps",
        600,
        "--seed-episodes",
        1,
        "--eval-every",
        600,
        "--eval-episodes",
        1,
        "--out",
        tmp_path / "scratch",
    )
    assert res.returncode == 0, res.stderr
    rows = list(csv.DictReader(open(tmp_path / "scratch" / "metrics.csv")))
    assert rows[0]["env_step"] == "200"  # from scratch the untrained agent is not evaluated at 0
    assert rows[0]["wm_loss"] == "" and rows[1]["wm_loss"] != ""  # no learning during the random seed episode
    # the reference's schedule: exploration decays from the first planned episode, not from the seed episodes
    assert float(rows[1]["explore_std"]) == 1.0 and float(rows[2]["explore_std"]) < 1.0
    info = read_checkpoint_info(tmp_path / "scratch")
    assert info.datasets == [] and info.config.preset == "tiny" and info.config.recipe == "paper"
    # a burst of one update per random seed step (100), then one per agent step of the 2 planned episodes
    assert json.loads((info.path / "state.json").read_text())["updates"] == 100 + 2 * 100


def test_collect_with_a_trained_agent(pretrained, tmp_path):
    res = run("collect", "--policy", f"agent:{pretrained / 'pre'}", "--episodes", 1, "--out", tmp_path)
    assert res.returncode == 0, res.stderr
    with open_dataset(tmp_path / "reach-v3_agent.hdf5") as ds:
        assert len(ds) == 1 and ds.metadata.policy["policy"] == "agent-mppi"
    assert_user_error(
        invoke(
            "collect", "--task", "dmc/cartpole-swingup", "--policy", f"agent:{pretrained / 'pre'}", "--out", tmp_path
        ),
        "do not fit dmc/cartpole-swingup",
    )


def test_finetune_vs_scratch_pools_seeds_into_means_and_a_plot(tmp_path):
    """The benchmark's --summarize: seeds run in separate invocations pool into one mean curve per kind."""
    for seed, (ft, sc) in enumerate([(0.2, 0.0), (0.6, 0.1)]):
        runs = {
            f"finetuned_seed{seed}": {"curve": [[500, 0.0, 0.0, 10.0], [1000, ft, ft / 2, 300.0]], "seconds": 600.0},
            f"scratch_seed{seed}": {"curve": [[500, 0.0, 0.0, 5.0], [1000, sc, 0.0, 20.0]], "seconds": 480.0},
        }
        (tmp_path / f"r{seed}.json").write_text(json.dumps({"task": "mw/push-v3", "steps": 1000, "runs": runs}))
    bench = os.path.join(os.path.dirname(__file__), "..", "benchmarks", "finetune_vs_scratch.py")
    res = subprocess.run(
        [sys.executable, bench, "--summarize", tmp_path / "r0.json", tmp_path / "r1.json", "--out", tmp_path / "pool"],
        capture_output=True,
        text=True,
    )
    assert res.returncode == 0, res.stderr
    assert "finetuned mean      10.0 min   2 seeds: 500: 0%/0% (return 10), 1000: 40%/20% (return 300)" in res.stdout
    assert "success_any +35%, success_final +20%, return +280; wall clock +2.0 min per run (+25%)" in res.stdout
    assert (tmp_path / "pool" / "finetune_vs_scratch.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    # a recipe that not every file shares (here a planner setting) is a kind of its own, not averaged in
    trust = {
        "task": "mw/push-v3",
        "steps": 1000,
        "set": ["mppi_trust_radius=0.2"],
        "runs": {"finetuned_seed0": {"curve": [[500, 0.5, 0.5, 900.0], [1000, 0.9, 0.7, 1400.0]], "seconds": 630.0}},
    }
    (tmp_path / "trust.json").write_text(json.dumps(trust))
    res = subprocess.run(
        [
            sys.executable,
            bench,
            "--summarize",
            tmp_path / "r0.json",
            tmp_path / "r1.json",
            tmp_path / "trust.json",
            "--out",
            tmp_path / "pool3",
        ],
        capture_output=True,
        text=True,
    )
    assert res.returncode == 0, res.stderr
    assert "finetuned mean      10.0 min   2 seeds: 500: 0%/0% (return 10), 1000: 40%/20% (return 300)" in res.stdout
    assert (
        "finetuned [mppi_trust_radius=0.2] minus scratch: success_any +85%, success_final +70%, return +1380"
        in res.stdout
    )
    res = subprocess.run(
        [sys.executable, bench, "--summarize", tmp_path / "r0.json", tmp_path / "r0.json"],
        capture_output=True,
        text=True,
    )
    assert (
        res.returncode == 1 and "finetuned_seed0 is in two of the files" in res.stderr and "Traceback" not in res.stderr
    )
    other = json.loads((tmp_path / "r1.json").read_text()) | {"task": "mw/pick-place-v3"}
    (tmp_path / "r2.json").write_text(json.dumps(other))
    res = subprocess.run(
        [sys.executable, bench, "--summarize", tmp_path / "r0.json", tmp_path / "r2.json"],
        capture_output=True,
        text=True,
    )
    assert res.returncode == 1 and "different tasks or budgets" in res.stderr and "Traceback" not in res.stderr
    (tmp_path / "r3.json").write_text('{"task": "mw/push-v3"')  # truncated
    res = subprocess.run([sys.executable, bench, "--summarize", tmp_path / "r3.json"], capture_output=True, text=True)
    assert (
        res.returncode == 1 and "not a results.json of this benchmark" in res.stderr and "Traceback" not in res.stderr
    )


def test_finetune_resume_of_a_complete_run_says_so_and_touches_nothing(pretrained, tmp_path):
    args = [
        "finetune",
        "--checkpoint",
        pretrained / "pre",
        "--task",
        "mw/reach-v3",
        "--steps",
        200,
        "--eval-every",
        200,
        "--eval-episodes",
        1,
        "--out",
        tmp_path / "ft",
    ]
    assert run(*args).returncode == 0
    before = {p: (p.stat().st_mtime_ns, p.read_bytes()) for p in (tmp_path / "ft").rglob("*") if p.is_file()}
    again = run(*args, "--resume")
    assert again.returncode == 0 and again.stderr == "", again.stderr
    assert again.stdout.splitlines() == [
        f"{tmp_path / 'ft'} is complete: it ran 200 of --steps 200 env steps; give a larger --steps to continue it"
    ]
    assert {p: (p.stat().st_mtime_ns, p.read_bytes()) for p in (tmp_path / "ft").rglob("*") if p.is_file()} == before


def test_act_policy_never_plans_and_is_recorded_so_each_fine_tuned_agent_evaluates_the_way_it_was_trained(
    pretrained, tmp_path, monkeypatch
):
    from dcwm_pipeline.agent.planners.mppi import MPPIPlanner
    from dcwm_pipeline.training.online import finetune, finetune_config

    def no_planning(*args, **kwargs):
        raise AssertionError("planned")

    monkeypatch.setattr(MPPIPlanner, "plan", no_planning)
    opts = {"checkpoint": str(pretrained / "pre"), "steps": 200, "eval_every": 200, "eval_episodes": 1}
    res = finetune(finetune_config(**opts, act="policy", out=str(tmp_path / "policy")))
    assert res["env_steps"] == 200 and res["act"] == "policy" and res["last"]["eval_success_any"] in (0.0, 1.0)
    assert read_checkpoint_info(tmp_path / "policy").config.plan is False  # how it acted, in the agent it wrote
    with pytest.raises(AssertionError, match="planned"):  # the default plans
        finetune(finetune_config(**opts, out=str(tmp_path / "planned")))
    monkeypatch.undo()
    res = finetune(finetune_config(**opts, out=str(tmp_path / "mppi"), overwrite=True))
    assert res["act"] == "mppi" and read_checkpoint_info(tmp_path / "mppi").config.plan is True
    for name, baselines in (("policy", {"scripted expert"}), ("mppi", {"prior policy", "scripted expert"})):
        ev = run("evaluate", "--checkpoint", tmp_path / name, "--episodes", 1, "--out", tmp_path / f"eval-{name}")
        assert ev.returncode == 0, ev.stderr  # no --mode: the agent's own way
        data = json.loads((tmp_path / f"eval-{name}" / "eval_info.json").read_text())
        assert data["mode"] == name and set(data["baselines"]) == baselines and f"({name}), 1 episodes" in ev.stdout
    assert_user_error(
        invoke(
            "finetune", "--checkpoint", pretrained / "pre", "--act", "plan", "--steps", 200, "--out", tmp_path / "bad"
        ),
        "--act must be one of mppi, policy",
    )
