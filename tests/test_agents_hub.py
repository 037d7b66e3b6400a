"""Agents on the Hub: `dcwm agents push` and `--checkpoint hf://USER/NAME[@REV]`, with the real huggingface_hub client
against the local stand-in for the Hub's endpoints (tests/hub_standin.py; the real Hub is out of reach here)."""

import csv
import json
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import yaml
from conftest import assert_user_error, invoke, run

from dcwm_pipeline.agent.hub import AGENT_FILES
from dcwm_pipeline.data.hub_push import push
from dcwm_pipeline.errors import DcwmError

pytestmark = pytest.mark.usefixtures("isolated_hf_caches")


@pytest.fixture(scope="module")
def trained(tmp_path_factory, small_datasets):
    """A tiny pretrained run on 3 reach episodes and its evaluation (2 episodes)."""
    root = tmp_path_factory.mktemp("agent")
    result = invoke(
        "pretrain",
        "--dataset",
        small_datasets["hdf5"],
        "--preset",
        "tiny",
        "--steps",
        "20",
        "--prior-steps",
        "5",
        "--out",
        root / "run",
    )
    assert result.returncode == 0, result.stderr
    result = invoke(
        "evaluate", "--checkpoint", root / "run", "--episodes", "2", "--no-baselines", "--out", root / "eval"
    )
    assert result.returncode == 0, result.stderr
    return root


def _returns(eval_dir):
    return [row["return"] for row in json.loads((eval_dir / "eval_info.json").read_text())["episodes"]]


def test_push_then_evaluate_and_collect_from_hf_give_the_local_numbers(hub, trained, tmp_path, monkeypatch):
    result = invoke("agents", "push", trained / "run", "alice/reach-agent", "--eval", trained / "eval")
    assert result.returncode == 0, result.stderr
    assert "use it as --checkpoint hf://alice/reach-agent" in result.stdout
    files = hub.state.models["alice/reach-agent"].resolve("main").files
    assert set(files) == {".gitattributes", *AGENT_FILES, "README.md", "eval_info.json"}
    assert (
        files["model.safetensors"][0] == (trained / "run" / "checkpoints" / "last" / "model.safetensors").read_bytes()
    )
    assert "alice/reach-agent" not in hub.state.repos  # a model repository, not a dataset one

    card = files["README.md"][0].decode()
    meta = yaml.safe_load(card.split("---")[1])
    assert meta["library_name"] == "dcwm" and "reach-v3" in meta["tags"]
    agg = json.loads((trained / "eval" / "eval_info.json").read_text())["aggregate"]
    metrics = {m["type"]: m["value"] for m in meta["model-index"][0]["results"][0]["metrics"]}
    assert metrics["success_any"] == round(agg["success_any"], 4) and metrics["return_mean"] == round(
        agg["return_mean"], 4
    )
    state = json.loads((trained / "run" / "checkpoints" / "last" / "state.json").read_text())
    assert state["datasets"][0]["sha256"] in card  # what it learned from, by content
    assert (
        "dcwm pretrain --dataset" in card
        and "--preset tiny" in card
        and "recipe / preset | offline-to-online / tiny" in card
    )

    result = invoke(
        "evaluate",
        "--checkpoint",
        "hf://alice/reach-agent",
        "--episodes",
        "2",
        "--no-baselines",
        "--out",
        tmp_path / "e",
    )
    assert result.returncode == 0, result.stderr
    assert _returns(tmp_path / "e") == _returns(trained / "eval")

    monkeypatch.setenv("HF_ENDPOINT", "http://127.0.0.1:9")  # nothing listens: the cached copy is enough
    result = invoke(
        "collect",
        "--policy",
        "agent:hf://alice/reach-agent",
        "--task",
        "mw/reach-v3",
        "--episodes",
        "1",
        "--out",
        tmp_path / "data",
    )
    assert result.returncode == 0, result.stderr
    result = invoke(
        "evaluate",
        "--checkpoint",
        "hf://alice/reach-agent",
        "--episodes",
        "2",
        "--no-baselines",
        "--out",
        tmp_path / "e2",
    )
    assert result.returncode == 0 and _returns(tmp_path / "e2") == _returns(trained / "eval")


def test_a_second_push_replaces_the_first_and_a_revision_pins_one(hub, trained, tmp_path):
    assert invoke("agents", "push", trained / "run", "alice/agent", "--eval", trained / "eval").returncode == 0
    first = hub.state.models["alice/agent"].branches["main"]
    assert invoke("agents", "push", trained / "run", "alice/agent").returncode == 0  # no evaluation this time
    files = hub.state.models["alice/agent"].resolve("main").files
    assert "eval_info.json" not in files and "Not evaluated" in files["README.md"][0].decode()
    result = invoke(
        "evaluate",
        "--checkpoint",
        f"hf://alice/agent@{first}",
        "--episodes",
        "2",
        "--no-baselines",
        "--out",
        tmp_path / "e",
    )
    assert result.returncode == 0, result.stderr
    assert _returns(tmp_path / "e") == _returns(trained / "eval")


def test_bad_agent_names_revisions_and_repositories_are_one_line(hub, trained, small_datasets, tmp_path):
    assert invoke("agents", "push", trained / "run", "alice/agent").returncode == 0
    evaluate = ("evaluate", "--episodes", "1", "--no-baselines", "--out", tmp_path / "e", "--checkpoint")
    assert_user_error(invoke(*evaluate, "hf://alice/agent@nope"), "revision 'nope' not found in agent alice/agent")
    assert_user_error(invoke(*evaluate, "hf://alice/agent@../../../etc"), "invalid revision")
    assert_user_error(invoke(*evaluate, "hf://alice/missing"), "agent alice/missing not found on")
    push(small_datasets["hdf5"], "alice/reach-data")
    assert_user_error(invoke(*evaluate, "hf://alice/reach-data"), "is a dataset, not an agent")

    from huggingface_hub import HfApi

    api = HfApi(endpoint=hub.url)
    api.create_repo("alice/other-model", repo_type="model")
    api.upload_file(
        path_or_fileobj=b"weights of some other library", path_in_repo="pytorch_model.bin", repo_id="alice/other-model"
    )
    assert_user_error(invoke(*evaluate, "hf://alice/other-model"), "holds no dcwm agent")
    assert not list((Path(os.environ["DCWM_CACHE"]) / "hub").rglob("*.partial"))  # no half-downloaded agent is left

    other = tmp_path / "other-eval"
    (other).mkdir()
    info = json.loads((trained / "eval" / "eval_info.json").read_text())
    another = Path(__file__).parent / "fixtures" / "checkpoint_format1"  # an evaluation of some other checkpoint
    (other / "eval_info.json").write_text(json.dumps({**info, "checkpoint": str(another)}))
    assert_user_error(
        invoke("agents", "push", trained / "run", "alice/agent", "--eval", other), "not the checkpoint pushed"
    )
    assert_user_error(invoke("agents", "push", trained / "run", "not a name"), "invalid Hub agent name")
    assert_user_error(invoke("agents", "push", "hf://alice/agent", "alice/copy"), "local run or checkpoint folder")


TINY_FINETUNE = {"steps": 200, "eval_every": 200, "eval_episodes": 1, "checkpoint_every": 200}


def _sweep_file(tmp_path: Path, **values) -> Path:
    """A tiny sweep of fine-tune → evaluate jobs (and the offline arm's evaluation) from a start agent."""
    spec = {
        "tasks": ["mw/reach-v3"],
        "seeds": [0, 1],
        "stages": ["finetune", "evaluate"],
        "arms": ["default", "offline"],
        "retries": 0,
        "finetune": TINY_FINETUNE,
        "evaluate": {"episodes": 1, "baselines": False},
        **values,
    }
    path = tmp_path / "sweep.yaml"
    path.write_text(yaml.safe_dump(spec))
    return path


@pytest.mark.slow
def _fetch_at_once(tmp_path, code: str) -> list[str]:
    """`code` (printing a path) in two processes started together once both have imported; what each printed."""
    go = tmp_path / "go"
    code = (
        "import pathlib, sys, time, huggingface_hub\nimport "
        "dcwm_pipeline.agent.hub\npathlib.Path(sys.argv[1]).touch()\n"
        f"while not pathlib.Path({str(go)!r}).exists(): time.sleep(0.005)\n" + code
    )
    ready = [tmp_path / f"ready-{i}" for i in range(2)]
    procs = [
        subprocess.Popen(
            [sys.executable, "-c", code, str(r)], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
        )
        for r in ready
    ]
    deadline = time.time() + 120
    while not all(r.exists() for r in ready) and time.time() < deadline:
        time.sleep(0.01)
    go.touch()
    results = [(p.wait(120), *p.communicate()) for p in procs]
    assert [r[0] for r in results] == [0, 0], results
    return [r[1].strip() for r in results]


@pytest.mark.parametrize("kind", ["agent", "dataset"])
def test_two_processes_fetching_one_revision_at_once_download_it_once_and_both_read_it(
    hub, trained, small_datasets, tmp_path, kind
):
    """The cache entry's claim (claims.py) orders them: the second waits for the first download, then reads its copy
    (without it, both download into the same temporary folder and one of them fails)."""
    if kind == "agent":
        assert invoke("agents", "push", trained / "run", "alice/agent").returncode == 0
        code, big = (
            "from dcwm_pipeline.agent.checkpoint import resolve_checkpoint as r; print(r('hf://alice/agent'))",
            "/model.safetensors",
        )
        cache = Path(os.environ["DCWM_CACHE"]) / "hub" / "agents" / "alice" / "agent" / "main"
    else:
        push(small_datasets["hdf5"], "alice/data")
        code, big = (
            "from dcwm_pipeline.data.hub import resolve_hub_path as r; print(r('hf://alice/data'))",
            "/meta/info.json",
        )
        cache = Path(os.environ["DCWM_CACHE"]) / "hub" / "datasets" / "alice" / "data" / "main"
    hub.state.log.clear()
    assert set(_fetch_at_once(tmp_path, code)) == {str(cache)}
    downloads = [
        c for c in hub.state.calls() if c.startswith("GET ") and "alice/" in c and "/resolve/" in c and c.endswith(big)
    ]
    assert len(downloads) == 1, hub.state.calls()
    assert sorted(p.name for p in cache.parent.iterdir()) == ["main"]  # no download folder or claim left beside it
    if kind == "agent":
        assert (cache / "model.safetensors").read_bytes() == (
            trained / "run/checkpoints/last/model.safetensors"
        ).read_bytes()
    else:
        from dcwm_pipeline.data import open_dataset

        with open_dataset(str(cache)) as reader:
            assert len(reader) == 3


def test_a_sweep_fine_tunes_and_evaluates_an_hf_agent_downloaded_once(hub, trained, tmp_path):
    from dcwm_pipeline.sweep.report import arm_curve, build_report
    from dcwm_pipeline.sweep.runner import prepare
    from dcwm_pipeline.sweep.spec import load_spec

    assert invoke("agents", "push", trained / "run", "alice/agent").returncode == 0
    first = hub.state.models["alice/agent"].branches["main"]
    assert invoke("agents", "push", trained / "run", "alice/agent").returncode == 0  # main moves on; `first` stays
    hub.state.log.clear()
    out = tmp_path / "sw"
    # the step-0 evaluation left out: the offline arm's evaluation of the same agent is the curve's point at 0
    file = _sweep_file(tmp_path, checkpoint="hf://alice/agent", finetune={**TINY_FINETUNE, "eval_at_start": False})
    res = run("sweep", "--file", file, "--workers", 2, "--out", out)
    assert res.returncode == 0, res.stdout + res.stderr
    downloads = [
        c for c in hub.state.calls() if c.startswith("GET /alice/agent/resolve/") and c.endswith("/model.safetensors")
    ]
    assert len(downloads) == 1, hub.state.calls()  # once, before the jobs; six jobs read the cached copy

    cached = (Path(os.environ["DCWM_CACHE"]) / "hub" / "agents" / "alice" / "agent" / "main").resolve()
    for seed in (0, 1):
        ft = yaml.safe_load((out / f"mw/reach-v3/{seed}/finetune/config.yaml").read_text())["finetune"]
        assert ft["checkpoint"] == "hf://alice/agent" and not ft["from_scratch"]
        with open(out / f"mw/reach-v3/{seed}/finetune/metrics.csv") as fh:
            assert [r["env_step"] for r in csv.DictReader(fh) if r["eval_success_any"]] == ["200"]  # no row at 0
        offline = json.loads((out / f"mw/reach-v3/{seed}/evaluate-offline/eval_info.json").read_text())
        assert offline["protocol"]["online_env_steps"] == 0 and offline["checkpoint"] == "hf://alice/agent"
        assert (
            json.loads((out / f"mw/reach-v3/{seed}/evaluate-offline/done").read_text())["options"]["checkpoint"]
            == "hf://alice/agent"
        )
    assert (cached / "model.safetensors").read_bytes() == (
        trained / "run/checkpoints/last/model.safetensors"
    ).read_bytes()

    report = build_report(out)
    curve = arm_curve(report.seeds, "default", "success_any")
    offline_result = next(s for s in report.seeds if s.arm == "offline" and s.seed == 0)
    assert list(curve) == [0, 200] and not report.missing  # report.png's fine-tuned line starts at the offline point
    assert curve[0]["mw/reach-v3"] == np.mean([s.success_any for s in report.seeds if s.arm == "offline"])
    assert offline_result.online_env_steps == 0

    # the same sweep from another agent (an earlier revision) is other jobs: refused where they are done
    with pytest.raises(DcwmError, match="done with other options"):
        prepare(load_spec(file, {"checkpoint": f"hf://alice/agent@{first}"}), out)


def test_a_sweep_from_a_bad_agent_is_one_line_before_anything_runs(hub, trained, small_datasets, tmp_path):
    assert invoke("agents", "push", trained / "run", "alice/agent").returncode == 0
    push(small_datasets["hdf5"], "alice/reach-data")
    out = tmp_path / "sw"
    sweep = ("sweep", "--file", _sweep_file(tmp_path), "--out", out, "--checkpoint")
    assert_user_error(invoke(*sweep, "hf://alice/agent@nope"), "revision 'nope' not found in agent alice/agent")
    assert_user_error(invoke(*sweep, "hf://alice/reach-data"), "is a dataset, not an agent")
    assert_user_error(invoke(*sweep, tmp_path / "nowhere"), "checkpoint not found")
    assert_user_error(invoke(*sweep, "hf://alice/agent", "--stages", "pretrain,finetune"), "not both")
    assert_user_error(invoke(*sweep, "hf://alice/agent", "--tasks", "dmc/walker-walk"), "cannot act in dmc/walker-walk")
    assert_user_error(
        invoke("sweep", "--file", _sweep_file(tmp_path, finetune={"checkpoint": "hf://alice/agent"}), "--out", out),
        "the agent a sweep starts from is its own `checkpoint:`",
    )
    assert not out.exists()
