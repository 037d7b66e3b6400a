"""The learning curve from 0 online steps: finetune's evaluation of the pretrained agent (which must not change
training), the evaluate plots built on it, and the sweep report's offline point and reference lines."""

import csv
import json

import numpy as np
from conftest import run
from matplotlib.axes import Axes
from safetensors.numpy import load_file

from dcwm_pipeline.evaluation.metrics import wilson_ci
from dcwm_pipeline.sweep.report import arm_curve, build_report, plot_report, write_report
from dcwm_pipeline.training.online import finetune, finetune_config

EVAL_OR_TIMING = {
    "eval_success_any",
    "eval_success_final",
    "eval_return",
    "eval_episodes",
    "eval_s",
    "elapsed_s",
    "env_steps_per_s",
}


def _rows(run_dir):
    with open(run_dir / "metrics.csv", newline="") as fh:
        return list(csv.DictReader(fh))


def test_evaluating_at_start_leaves_training_bit_identical(pretrained, tmp_path):
    opts = {
        "checkpoint": str(pretrained / "pre"),
        "steps": 400,
        "eval_every": 200,
        "eval_episodes": 2,
        "checkpoint_every": 200,
        "loggers": ("csv",),
    }
    with_eval = finetune(finetune_config(**opts, out=str(tmp_path / "with"), eval_at_start=True))["run_dir"]
    without = finetune(finetune_config(**opts, out=str(tmp_path / "without"), eval_at_start=False))["run_dir"]
    a, b = _rows(with_eval), _rows(without)
    assert [r["env_step"] for r in a] == ["0", "200", "400"] and [r["env_step"] for r in b] == ["200", "400"]
    assert a[0]["eval_episodes"] == "2" and a[0]["eval_success_any"] != "" and float(a[0]["eval_s"]) > 0
    assert a[0]["wm_loss"] == a[0]["episode_return"] == ""  # no episode, no update: an evaluation only
    for ra, rb in zip(a[1:], b):
        assert {k: v for k, v in ra.items() if k not in EVAL_OR_TIMING} == {
            k: v for k, v in rb.items() if k not in EVAL_OR_TIMING
        }
    for name in ("model.safetensors", "optim.safetensors"):  # weights, optimiser moments and the agent's generator
        ta, tb = (load_file(str(d / "checkpoints" / "last" / name)) for d in (with_eval, without))
        assert ta.keys() == tb.keys() and all(np.array_equal(ta[k], tb[k]) for k in ta), name


def test_resuming_does_not_evaluate_at_start_again(pretrained, tmp_path):
    opts = {
        "checkpoint": str(pretrained / "pre"),
        "eval_every": 200,
        "eval_episodes": 1,
        "checkpoint_every": 200,
        "loggers": ("csv",),
        "out": str(tmp_path / "ft"),
    }
    finetune(finetune_config(**opts, steps=200))
    finetune(finetune_config(**opts, steps=400, resume=True))
    assert [r["env_step"] for r in _rows(tmp_path / "ft")] == ["0", "200", "400"]


def test_no_eval_at_start_flag(pretrained, tmp_path):
    res = run(
        "finetune",
        "--checkpoint",
        pretrained / "pre",
        "--steps",
        200,
        "--eval-every",
        200,
        "--eval-episodes",
        1,
        "--no-eval-at-start",
        "--logger",
        "csv",
        "--out",
        tmp_path / "ft",
    )
    assert res.returncode == 0, res.stderr
    assert [r["env_step"] for r in _rows(tmp_path / "ft")] == ["200"]


def test_wilson_interval_is_wide_where_few_episodes_all_succeed():
    lo, hi = wilson_ci(5, 5)
    assert hi == 1.0 and 0.5 < lo < 0.6  # a bootstrap of five successes would be [1, 1]
    lo, hi = wilson_ci(0, 10)
    assert lo == 0.0 and 0.25 < hi < 0.35
    lo, hi = wilson_ci(10, 20)
    assert lo < 0.5 < hi and abs((0.5 - lo) - (hi - 0.5)) < 1e-9


def _done(out, task, seed, folder, stage, arm, result, upstream=None, options=None):
    job = out / task / str(seed) / folder
    job.mkdir(parents=True)
    (job / "done").write_text(
        json.dumps(
            {
                "task": task,
                "seed": seed,
                "stage": stage,
                "arm": arm,
                "options": options or {},
                "upstream": upstream,
                "dir": str(job),
                "seconds": 60.0,
                "result": result,
            }
        )
    )


def _evaluation(success, online_env_steps, baselines):
    return {
        "aggregate": {"success_any": success, "success_final": success, "return_mean": 100.0 * success},
        "online_env_steps": online_env_steps,
        "baselines": {
            name: {"success_any": v, "success_final": v, "return_mean": 100.0 * v, "episodes": 10}
            for name, v in baselines.items()
        },
    }


def _finetune(curve):
    return {
        "env_steps": max(curve),
        "evaluations": [
            {"env_step": s, "success_any": v, "success_final": v, "return": 100.0 * v} for s, v in curve.items()
        ],
    }


def test_the_report_starts_the_fine_tuned_curve_at_its_step_0_evaluation(tmp_path):
    out = tmp_path / "sweep"
    _done(out, "mw/reach-v3", 0, "finetune", "finetune", "default", _finetune({0: 0.4, 200: 0.8}), upstream="pre")
    _done(out, "mw/reach-v3", 0, "evaluate", "evaluate", "default", _evaluation(0.9, 200, {"scripted expert": 1.0}))
    report = write_report(build_report(out))
    assert arm_curve(report.seeds, "default", "success_any") == {0: {"mw/reach-v3": 0.4}, 200: {"mw/reach-v3": 0.9}}
    assert report.rows[0]["success_any@0"] == 0.4 and report.arms.names == ["default", "expert"]
    assert (out / "report" / "report.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_the_report_takes_the_offline_arm_as_the_point_at_0_and_the_prior_policy_as_a_level(tmp_path, monkeypatch):
    out = tmp_path / "sweep"
    _done(out, "mw/reach-v3", 0, "finetune", "finetune", "default", _finetune({0: 0.4, 200: 0.8}), upstream="pre")
    _done(
        out,
        "mw/reach-v3",
        0,
        "evaluate-offline",
        "evaluate",
        "offline",
        _evaluation(0.5, 0, {"prior policy": 0.3, "scripted expert": 1.0}),
    )
    report = build_report(out)
    assert report.arms.names == ["bc", "offline", "default", "expert"]
    assert arm_curve(report.seeds, "default", "success_any")[0] == {"mw/reach-v3": 0.5}  # the offline arm's evaluation
    levels = []
    monkeypatch.setattr(Axes, "axhline", lambda self, y, **kw: levels.append((round(y), kw["label"])))
    plot_report(report, tmp_path / "report.png")
    assert levels == [(30, "prior policy, offline (1 task)"), (100, "scripted expert (1 task)")] * 2
