"""`evaluate --log-model`: the real episode beside the model's predictions in one MCAP file, read back by mcap's own
readers, by `read_model_log`, by `datasets inspect`, and by Rerun."""

import json
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest
import torch
from conftest import assert_user_error, invoke, run
from mcap.reader import make_reader

from dcwm_pipeline.agent import load_agent
from dcwm_pipeline.agent.model.world_model import code_cross_entropy, fast_softmax
from dcwm_pipeline.agent.model_log import TOPICS, read_model_log
from dcwm_pipeline.data import open_dataset


@pytest.fixture(scope="module")
def logged(tmp_path_factory):
    """A tiny checkpoint evaluated twice on the same seeds: with --log-model and without."""
    root = tmp_path_factory.mktemp("model_log")
    assert run("collect", "--episodes", 2, "--format", "hdf5,mcap", "--out", root / "data").returncode == 0
    res = run(
        "pretrain",
        "--dataset",
        root / "data" / "reach-v3_scripted.hdf5",
        "--preset",
        "tiny",
        "--steps",
        20,
        "--prior-steps",
        5,
        "--out",
        root / "pre",
    )
    assert res.returncode == 0, res.stderr
    common = ("evaluate", "--checkpoint", root / "pre", "--episodes", 2, "--no-baselines", "--video-size", 32)
    res = run(*common, "--log-model", "--videos", 1, "--out", root / "logged")
    assert res.returncode == 0, res.stderr
    plain = run(*common, "--batch-envs", 1, "--out", root / "plain")  # --log-model plans them one at a time too
    assert plain.returncode == 0, plain.stderr
    return root


def test_log_model_writes_one_indexed_protobuf_mcap_per_episode_next_to_the_videos(logged):
    info = json.loads((logged / "logged" / "eval_info.json").read_text())
    paths = [logged / "logged" / e["model_log"] for e in info["episodes"]]
    assert [p.name for p in paths] == ["episode_000_seed10000000.mcap", "episode_001_seed10000001.mcap"]
    assert (logged / "logged" / info["episodes"][0]["video"]).parent == paths[0].parent  # beside the mp4
    with open(paths[0], "rb") as fh:
        summary = make_reader(fh).get_summary()
    assert summary.chunk_indexes and all(c.compression == "zstd" for c in summary.chunk_indexes)
    topics = {c.topic: summary.schemas[c.schema_id] for c in summary.channels.values()}
    assert set(TOPICS) <= set(topics) and {"/observation/state", "/action", "/reward"} <= set(topics)
    assert all(s.encoding == "protobuf" for s in topics.values())
    assert topics["/observation/images/corner2"].name == "foxglove.CompressedImage"
    counts = summary.statistics.channel_message_counts
    by_topic = {c.topic: counts[i] for i, c in summary.channels.items()}
    assert by_topic["/model/reward"] == by_topic["/action"] == 100 and by_topic["/observation/images/corner2"] == 101


def test_log_model_leaves_the_evaluation_results_unchanged(logged):
    with_log, plain = (json.loads((logged / d / "eval_info.json").read_text()) for d in ("logged", "plain"))
    drop = lambda rows: [{k: v for k, v in r.items() if k not in ("video", "model_log")} for r in rows]  # noqa: E731
    assert drop(with_log["episodes"]) == drop(plain["episodes"]) and with_log["aggregate"] == plain["aggregate"]
    assert "model_log" not in plain["episodes"][0]


def test_read_model_log_gives_the_real_episode_and_predictions_on_one_step_axis(logged):
    path = logged / "logged" / "videos" / "episode_000_seed10000000.mcap"
    log = read_model_log(path)
    ep = log.episode
    with open_dataset(path) as ds:  # the file is also a one-episode dcwm dataset
        assert len(ds) == 1 and ds.metadata.cameras == ("corner2",)
    T, gamma, H = ep.length, log.info["gamma"], log.info["horizon"]
    assert T == 100 and log.time[1] == pytest.approx(1 / 40) and ep.images["corner2"].shape == (101, 32, 32, 3)
    np.testing.assert_array_equal(log["reward.real"], ep.rewards)
    np.testing.assert_array_equal(log["plan.chosen"], ep.actions)  # the action the planner returned is the one taken
    to_go = log["value.return_to_go"]
    np.testing.assert_allclose(to_go[:-1], ep.rewards[:-1] + gamma * to_go[1:], rtol=1e-5)
    np.testing.assert_allclose(log["reward.error"], log["reward.predicted"] - log["reward.real"], atol=1e-4)
    assert (
        np.isnan(log["dynamics.horizon_code_acc"][: H - 1]).all()
        and np.isfinite(log["dynamics.horizon_code_acc"][H - 1 :]).all()
    )
    usage = log["dynamics.codebook_usage"]
    assert (np.diff(usage) >= 0).all() and 0 < usage[-1] <= 1
    # the recipe's trust region: every chosen action inside its box, the box around the prior policy's action
    assert (log["plan.trust_low"] <= log["plan.chosen"] + 1e-6).all() and (
        log["plan.chosen"] <= log["plan.trust_high"] + 1e-6
    ).all()
    np.testing.assert_allclose(np.clip(log["plan.prior"] + 0.05, -1, 1), log["plan.trust_high"], atol=1e-6)
    returns = log["plan.elite_returns"]
    assert returns.shape[0] == T and (np.diff(returns, axis=1) <= 1e-5).all()  # best first
    np.testing.assert_allclose(log["value.planner_return"], returns[:, 0])


def test_the_logged_predictions_are_the_models_own_step_by_step(logged):
    """The batched pass after the episode gives what the model says at each step when asked one step at a time."""
    log = read_model_log(logged / "logged" / "videos" / "episode_001_seed10000001.mcap")
    agent = load_agent(logged / "pre", device="cpu")
    m, H = agent.model, agent.cfg.planner.mppi_horizon
    obs, act = torch.as_tensor(log.episode.observations), torch.as_tensor(log.episode.actions)
    with torch.no_grad():
        for t in (0, 37, 99):
            feat = m.features(m.encode(obs[t : t + 1]))
            target = m.fsq.codes_to_indices(m.encode(obs[t + 1 : t + 2]))
            logits = m.dynamics_logits(feat, act[t : t + 1])
            reward = m.predict_reward(feat, act[t : t + 1], m.expected_features(fast_softmax(logits)))
            assert log["reward.predicted"][t] == pytest.approx(float(reward), abs=1e-4)
            assert log["dynamics.surprise"][t] == pytest.approx(float(code_cross_entropy(logits, target)), abs=1e-4)
            assert log["dynamics.next_code_acc"][t] == pytest.approx(
                float((logits.argmax(-1) == target).float().mean())
            )
            assert log["value.q_chosen"][t] == pytest.approx(float(m.q(feat, act[t : t + 1]).mean()), abs=1e-4)
            if t < H - 1:
                continue
            f = m.features(m.encode(obs[t + 1 - H : t + 2 - H]))
            for h in range(H):
                lg = m.dynamics_logits(f, act[t + 1 - H + h : t + 2 - H + h])
                f = m.expected_features(fast_softmax(lg))
            hits = lg.argmax(-1) == target
            assert log["dynamics.horizon_code_acc"][t] == pytest.approx(float(hits.float().mean()))


def test_datasets_inspect_summarises_the_model_topics(logged):
    path = logged / "logged" / "videos" / "episode_000_seed10000000.mcap"
    res = run("datasets", "inspect", path, "--json")
    assert res.returncode == 0, res.stderr
    model = json.loads(res.stdout)["model"]
    expected = read_model_log(path).summary()
    assert model["surprise_mean"] == pytest.approx(expected["surprise_mean"]) and model["horizon"] == 3
    assert model["reward_mae"] == pytest.approx(np.mean(np.abs(read_model_log(path)["reward.error"])), rel=1e-4)
    table = run("datasets", "inspect", path)
    assert table.returncode == 0 and "model: surprise" in table.stdout and "model: reward" in table.stdout
    plain = run("datasets", "inspect", logged / "data" / "reach-v3_scripted.mcap", "--json")
    assert plain.returncode == 0 and "model" not in json.loads(plain.stdout)


def test_log_model_without_a_checkpoint_and_reading_a_plain_dataset_are_one_line_errors(logged, tmp_path):
    assert_user_error(
        invoke("evaluate", "--policy", "scripted", "--task", "mw/reach-v3", "--log-model", "--out", tmp_path / "e"),
        "--log-model",
    )
    from dcwm_pipeline.errors import DcwmError

    with pytest.raises(DcwmError, match="episodes; a model log holds one"):
        read_model_log(logged / "data" / "reach-v3_scripted.mcap")


@pytest.mark.skipif(
    shutil.which("rerun") is None and not Path(__import__("sys").executable).with_name("rerun").exists(),
    reason="rerun-sdk is not installed",
)
def test_rerun_reads_the_model_log(logged, tmp_path):
    """Rerun's MCAP loader (rerun-sdk 0.26: `rerun mcap convert`) decodes every topic from the embedded protobuf
    schemas."""
    rerun_dataframe = pytest.importorskip("rerun.dataframe")
    import sys

    exe = shutil.which("rerun") or str(Path(sys.executable).with_name("rerun"))
    path = logged / "logged" / "videos" / "episode_000_seed10000000.mcap"
    subprocess.run(
        [exe, "mcap", "convert", str(path), "-o", str(tmp_path / "log.rrd")],
        check=True,
        capture_output=True,
        timeout=120,
    )
    rec = rerun_dataframe.load_recording(str(tmp_path / "log.rrd"))
    table = rec.view(index="log_time", contents="/model/reward").select().read_all()
    messages = [row[0] for row in table.column("/model/reward:dcwm.RewardStep:message").to_pylist() if row]
    assert len(messages) == 100
    np.testing.assert_allclose([m["predicted"] for m in messages], read_model_log(path)["reward.predicted"], rtol=1e-6)
    images = rec.view(index="log_time", contents="/observation/images/corner2").select().read_all()
    frames = [
        row[0]
        for row in images.column("/observation/images/corner2:foxglove.CompressedImage:message").to_pylist()
        if row
    ]
    assert len(frames) == 101 and frames[0]["format"] == "jpeg"


def test_the_foxglove_layout_plots_only_logged_fields_and_places_every_panel():
    import re

    from dcwm_pipeline.agent.model_log import PREFIX

    layout = json.loads((Path(__file__).parents[1] / "configs" / "foxglove" / "dcwm-inspect.json").read_text())
    fields = {f"{topic}.{f}" for topic, (_, names, _, _) in TOPICS.items() for f in names}
    assert PREFIX and fields
    plotted = [p["value"] for k, panel in layout["configById"].items() if k.startswith("Plot!") for p in panel["paths"]]
    assert plotted and all(re.sub(r"\[-?\d+\]$", "", v) in fields for v in plotted), plotted
    assert layout["configById"]["Image!camera"]["imageMode"]["imageTopic"] == "/observation/images/corner2"

    def leaves(node):
        return [node] if isinstance(node, str) else leaves(node["first"]) + leaves(node["second"])

    assert sorted(leaves(layout["layout"])) == sorted(layout["configById"])


def test_finetune_logs_its_evaluation_episodes_every_k_env_steps(logged, tmp_path):
    res = run(
        "finetune",
        "--checkpoint",
        logged / "pre",
        "--steps",
        400,
        "--eval-every",
        200,
        "--eval-episodes",
        1,
        "--log-model-every",
        400,
        "--out",
        tmp_path / "ft",
    )
    assert res.returncode == 0, res.stderr
    assert sorted(p.name for p in (tmp_path / "ft" / "model_logs").iterdir()) == ["400"]  # not at 200: K is 400
    log = read_model_log(tmp_path / "ft" / "model_logs" / "400" / "episode_000_seed10000000.mcap")
    assert log.info["env_steps"] == 400 and log.episode.length == 100 and np.isfinite(log["value.planner_return"]).all()
