"""Agents on the Hub: `dcwm agents push` and `--checkpoint hf://USER/NAME[@REV]`, with the real huggingface_hub client
against the local stand-in for the Hub's endpoints (tests/hub_standin.py; the real Hub is out of reach here)."""

import json
from pathlib import Path

import pytest
import yaml
from conftest import assert_user_error, invoke

from dcwm_pipeline.agent.hub import AGENT_FILES
from dcwm_pipeline.data.hub import push

pytestmark = pytest.mark.usefixtures("isolated_hf_caches")


@pytest.fixture(scope="module")
def trained(tmp_path_factory, small_datasets):
    """A tiny pretrained run on 3 reach episodes and its evaluation (2 episodes)."""
    root = tmp_path_factory.mktemp("agent")
    result = invoke("pretrain", "--dataset", small_datasets["hdf5"], "--preset", "tiny", "--steps", "20", "--out", root / "run")
    assert result.returncode == 0, result.stderr
    result = invoke("evaluate", "--checkpoint", root / "run", "--episodes", "2", "--no-baselines", "--out", root / "eval")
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
    assert files["model.safetensors"][0] == (trained / "run" / "checkpoints" / "last" / "model.safetensors").read_bytes()
    assert "alice/reach-agent" not in hub.state.repos  # a model repository, not a dataset one

    card = files["README.md"][0].decode()
    meta = yaml.safe_load(card.split("---")[1])
    assert meta["library_name"] == "dcwm" and "reach-v3" in meta["tags"]
    agg = json.loads((trained / "eval" / "eval_info.json").read_text())["aggregate"]
    metrics = {m["type"]: m["value"] for m in meta["model-index"][0]["results"][0]["metrics"]}
    assert metrics["success_any"] == round(agg["success_any"], 4) and metrics["return_mean"] == round(agg["return_mean"], 4)
    state = json.loads((trained / "run" / "checkpoints" / "last" / "state.json").read_text())
    assert state["datasets"][0]["sha256"] in card  # what it learned from, by content
    assert "dcwm pretrain --dataset" in card and "--preset tiny" in card and "recipe / preset | offline-to-online / tiny" in card

    result = invoke("evaluate", "--checkpoint", "hf://alice/reach-agent", "--episodes", "2", "--no-baselines", "--out", tmp_path / "e")
    assert result.returncode == 0, result.stderr
    assert _returns(tmp_path / "e") == _returns(trained / "eval")

    monkeypatch.setenv("HF_ENDPOINT", "http://127.0.0.1:9")  # nothing listens: the cached copy is enough
    result = invoke("collect", "--policy", "agent:hf://alice/reach-agent", "--task", "mw/reach-v3", "--episodes", "1",
                    "--out", tmp_path / "data")
    assert result.returncode == 0, result.stderr
    result = invoke("evaluate", "--checkpoint", "hf://alice/reach-agent", "--episodes", "2", "--no-baselines", "--out", tmp_path / "e2")
    assert result.returncode == 0 and _returns(tmp_path / "e2") == _returns(trained / "eval")


def test_a_second_push_replaces_the_first_and_a_revision_pins_one(hub, trained, tmp_path):
    assert invoke("agents", "push", trained / "run", "alice/agent", "--eval", trained / "eval").returncode == 0
    first = hub.state.models["alice/agent"].branches["main"]
    assert invoke("agents", "push", trained / "run", "alice/agent").returncode == 0  # no evaluation this time
    files = hub.state.models["alice/agent"].resolve("main").files
    assert "eval_info.json" not in files and "Not evaluated" in files["README.md"][0].decode()
    result = invoke("evaluate", "--checkpoint", f"hf://alice/agent@{first}", "--episodes", "2", "--no-baselines",
                    "--out", tmp_path / "e")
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
    api.upload_file(path_or_fileobj=b"weights of some other library", path_in_repo="pytorch_model.bin", repo_id="alice/other-model")
    assert_user_error(invoke(*evaluate, "hf://alice/other-model"), "holds no dcwm agent")
    assert not any(p.name.endswith(".partial") for p in (tmp_path.parent).rglob("*.partial"))

    other = tmp_path / "other-eval"
    (other).mkdir()
    info = json.loads((trained / "eval" / "eval_info.json").read_text())
    another = Path(__file__).parent / "fixtures" / "checkpoint_format1"  # an evaluation of some other checkpoint
    (other / "eval_info.json").write_text(json.dumps({**info, "checkpoint": str(another)}))
    assert_user_error(invoke("agents", "push", trained / "run", "alice/agent", "--eval", other), "not the checkpoint pushed")
    assert_user_error(invoke("agents", "push", trained / "run", "not a name"), "invalid Hub agent name")
    assert_user_error(invoke("agents", "push", "hf://alice/agent", "alice/copy"), "local run or checkpoint folder")
