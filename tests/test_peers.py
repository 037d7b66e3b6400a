"""The model-free peers (dcwm_pipeline.peers): RLPD's pieces on SB3, dcwm episodes as d3rlpy's dataset, the `rlpd`,
`iql` and `calql` arms end to end through `dcwm sweep` on a real MetaWorld task (collect → finetune → evaluate →
report; d3rlpy on gymnasium 1.4), and the one-line errors of a peer arm."""

import csv
import dataclasses
import json

import numpy as np
import pytest
import torch as th
import yaml
from conftest import assert_user_error, invoke, run

from dcwm_pipeline.data.episode import Episode
from dcwm_pipeline.peers import D3RLPY_INSTALL, PEERS
from dcwm_pipeline.sweep.spec import build_spec, plan

TASK = "mw/reach-v3"
TINY_RLPD = [
    "--set",
    "collect.episodes=3",
    "--set",
    "collect.formats=[mcap]",  # the peer reads MCAP through dcwm's readers
    "--set",
    "finetune.steps=400",
    "--set",
    "finetune.eval_every=400",
    "--set",
    "finetune.eval_episodes=1",
    "--set",
    "evaluate.episodes=3",
    "--set",
    "finetune.overrides.hidden_dims=[32,32]",
    "--set",
    "finetune.overrides.batch_size=64",
]
TINY_D3RLPY = [
    *TINY_RLPD[:-4],
    "--set",
    "finetune.overrides.actor_hidden_dims=[32,32]",  # a few hundred steps each
    "--set",
    "finetune.overrides.critic_hidden_dims=[32,32]",
    "--set",
    "finetune.overrides.batch_size=64",
    "--set",
    "finetune.overrides.offline_steps=200",
]


def test_symmetric_buffer_draws_half_its_batch_from_the_offline_data():
    import gymnasium as gym

    from dcwm_pipeline.peers.sb3_parts import SymmetricReplayBuffer

    box = gym.spaces.Box(-1, 1, (3,), np.float32)
    offline = {
        "observations": np.full((50, 3), 7, np.float32),
        "actions": np.zeros((50, 3), np.float32),
        "rewards": np.zeros((50, 1), np.float32),
        "next_observations": np.full((50, 3), 7, np.float32),
        "dones": np.zeros((50, 1), np.float32),
    }
    buf = SymmetricReplayBuffer(100, box, box, "cpu", offline=offline, offline_ratio=0.5, seed=0)
    assert (buf.sample(8).observations == 7).all()  # no online step yet: all offline
    for _ in range(5):
        buf.add(np.zeros((1, 3)), np.zeros((1, 3)), np.zeros((1, 3)), np.zeros(1), np.zeros(1), [{}])
    batch = buf.sample(64)
    assert batch.observations.shape == (64, 3) and int((batch.observations[:, 0] == 7).sum()) == 32


def test_critic_ensemble_has_layer_norm_a_subset_target_and_a_mean_for_the_actor():
    import gymnasium as gym

    from dcwm_pipeline.peers.sb3_parts import RLPDPolicy

    box = gym.spaces.Box(-1, 1, (4,), np.float32)
    policy = RLPDPolicy(
        box, box, lambda _: 3e-4, net_arch=[16, 16], n_critics=10, n_min_critics=2, share_features_extractor=False
    )
    assert sum(isinstance(m, th.nn.LayerNorm) for m in policy.critic.modules()) == 20
    obs, act = th.zeros(5, 4), th.zeros(5, 4)
    qs = policy.critic(obs, act)
    assert len(qs) == 10 and len(policy.critic_target(obs, act)) == 2  # the loss: every critic; the target: two of them
    mean = policy.critic(obs, act.clone().requires_grad_())  # the actor's actions carry its gradient
    assert len(mean) == 1 and th.allclose(mean[0], th.stack(qs).mean(0))


@pytest.mark.slow
def test_rlpd_arm_runs_through_the_sweep_into_the_report_and_dcwm_evaluate_reads_it(tmp_path):
    out = tmp_path / "sweep"
    res = run(
        "sweep",
        "--tasks",
        TASK,
        "--stages",
        "collect,finetune,evaluate",
        "--arms",
        "rlpd",
        "--workers",
        "1",
        "--out",
        out,
        *TINY_RLPD,
    )
    assert res.returncode == 0, res.stdout + res.stderr
    job = out / TASK / "0"
    assert not (job / "pretrain").exists()  # a peer has no pretraining phase
    done = json.loads((job / "finetune-rlpd" / "done").read_text())
    assert done["result"]["env_steps"] == 400 and done["result"]["peer"] == "rlpd"
    assert 0 < done["core_seconds"] and 0 < done["seconds"]
    assert json.loads((job / "finetune-rlpd" / "peer.json").read_text())["datasets"][0]["path"].endswith(".mcap")
    ev = json.loads((job / "evaluate-rlpd" / "eval_info.json").read_text())
    assert [e["seed"] for e in ev["episodes"]] == [10_000_000, 10_000_001, 10_000_002]  # dcwm evaluate's seeds
    with open(out / "report" / "arms.csv", newline="") as fh:
        rows = {r["task"]: r for r in csv.DictReader(fh)}
    row = rows[TASK]
    for metric in ("success_any", "success_final"):
        assert 0.0 <= float(row[f"rlpd.{metric}"]) <= 1.0
    assert float(row["rlpd.final_return"]) == pytest.approx(ev["aggregate"]["return_mean"])
    again = invoke("evaluate", "--checkpoint", job / "finetune-rlpd", "--episodes", "3", "--out", tmp_path / "ev")
    assert again.returncode == 0, again.stdout + again.stderr
    assert json.loads((tmp_path / "ev" / "eval_info.json").read_text())["aggregate"] == ev["aggregate"]


def test_d3rlpy_dataset_keeps_every_step_and_ends_each_episode_as_it_ended():
    from dcwm_pipeline.peers.d3rlpy_peers import mdp_dataset

    def episode(n: int, terminated: bool, value: float) -> Episode:
        ends = np.arange(n) == n - 1
        return Episode(
            np.full((n + 1, 3), value, np.float32),
            np.zeros((n, 2), np.float32),
            np.ones(n, np.float32),
            ends & terminated,
            ends & (not terminated),
            np.zeros(n, bool),
        )

    data = mdp_dataset([episode(5, False, 1.0), episode(4, True, 2.0)])
    first, second = data.episodes
    assert (first.size(), second.size()) == (5, 4) and (first.terminated, second.terminated) == (False, True)
    assert (first.observations == 1).all() and (second.observations == 2).all()
    assert data.transition_count == 4 + 4  # d3rlpy drops a timed-out episode's last step (no next observation)


@pytest.mark.slow
def test_iql_and_calql_arms_pretrain_offline_then_fine_tune_through_the_sweep_and_dcwm_evaluate_reads_them(tmp_path):
    out = tmp_path / "sweep"
    res = run(
        "sweep",
        "--tasks",
        TASK,
        "--stages",
        "collect,finetune,evaluate",
        "--arms",
        "iql,calql",
        "--workers",
        "1",
        "--out",
        out,
        *TINY_D3RLPY,
    )
    assert res.returncode == 0, res.stdout + res.stderr
    job = out / TASK / "0"
    with open(out / "report" / "arms.csv", newline="") as fh:
        row = {r["task"]: r for r in csv.DictReader(fh)}[TASK]
    for arm in ("iql", "calql"):
        done = json.loads((job / f"finetune-{arm}" / "done").read_text())
        assert done["result"]["env_steps"] == 400 and done["result"]["peer"] == arm and 0 < done["core_seconds"]
        record = json.loads((job / f"finetune-{arm}" / "peer.json").read_text())
        assert record["library"] == "d3rlpy 2.8.1" and record["offline_steps"] == 200
        assert record["datasets"][0]["path"].endswith(".mcap") and record["settings"]["critic_hidden_dims"] == [32, 32]
        with open(job / f"finetune-{arm}" / "metrics.csv", newline="") as fh:
            rows = list(csv.DictReader(fh))
        assert [int(r["env_step"]) for r in rows] == [200, 400] and rows[-1]["eval_success_any"] != ""
        ev = json.loads((job / f"evaluate-{arm}" / "eval_info.json").read_text())
        assert [e["seed"] for e in ev["episodes"]] == [10_000_000, 10_000_001, 10_000_002]
        for metric in ("success_any", "success_final"):
            assert 0.0 <= float(row[f"{arm}.{metric}"]) <= 1.0
        assert float(row[f"{arm}.final_return"]) == pytest.approx(ev["aggregate"]["return_mean"])
    again = invoke("evaluate", "--checkpoint", job / "finetune-calql", "--episodes", "3", "--out", tmp_path / "ev")
    assert again.returncode == 0, again.stdout + again.stderr
    ev = json.loads((job / "evaluate-calql" / "eval_info.json").read_text())
    assert json.loads((tmp_path / "ev" / "eval_info.json").read_text())["aggregate"] == ev["aggregate"]


def test_a_d3rlpy_peer_arm_without_d3rlpy_is_one_line_naming_its_no_deps_install(tmp_path, monkeypatch):
    monkeypatch.setitem(PEERS, "iql", dataclasses.replace(PEERS["iql"], library="dcwm_no_such_library"))
    res = invoke("sweep", "--tasks", TASK, "--arms", "default,iql", "--out", tmp_path / "sweep")
    assert_user_error(res, "pip install --no-deps gym==0.26.2 d3rlpy==2.8.1")
    assert D3RLPY_INSTALL.startswith("pip install -c constraints.txt -e '.[peers]' && ")
    assert not (tmp_path / "sweep").exists()  # before any job


def test_a_peer_arm_without_its_library_is_one_line_naming_the_install_command(tmp_path, monkeypatch):
    monkeypatch.setitem(PEERS, "rlpd", dataclasses.replace(PEERS["rlpd"], library="dcwm_no_such_library"))
    res = invoke("sweep", "--tasks", TASK, "--arms", "default,rlpd", "--out", tmp_path / "sweep")
    assert_user_error(res, "pip install -c constraints.txt -e '.[peers]'")
    assert not (tmp_path / "sweep").exists()  # before any job


def test_an_unknown_peer_or_arm_is_one_line_listing_the_known_ones(tmp_path):
    file = tmp_path / "sweep.yaml"
    file.write_text(yaml.safe_dump({"tasks": [TASK], "arms": {"mine": {"peer": "iql-nope"}}}))
    assert_user_error(
        invoke("sweep", "--file", file, "--out", tmp_path / "a"),
        "unknown peer 'iql-nope'; known peers: rlpd, iql, calql",
    )
    assert_user_error(invoke("sweep", "--tasks", TASK, "--arms", "rlpdd", "--out", tmp_path / "b"), "rlpd, rlpd-utd20")


def test_the_peers_arm_set_trains_its_peer_from_the_collect_files_beside_dcwm_from_its_pretrain():
    spec = build_spec({"tasks": [TASK], "arms": "peers"})
    ups = {job.key: up.key if up else None for job, up in plan(spec, None)}
    assert ups[f"{TASK}/0/finetune-rlpd"] == f"{TASK}/0/collect"
    assert ups[f"{TASK}/0/evaluate-rlpd"] == f"{TASK}/0/finetune-rlpd"
    assert ups[f"{TASK}/0/finetune"] == f"{TASK}/0/pretrain"
    for arm in ("iql", "calql"):  # pretrained offline by their own finetune jobs, from the same collect files
        assert ups[f"{TASK}/0/finetune-{arm}"] == f"{TASK}/0/collect"
        assert ups[f"{TASK}/0/evaluate-{arm}"] == f"{TASK}/0/finetune-{arm}"
    assert spec.arm("rlpd").to_dict()["peer"] == "rlpd"


def test_a_dcwm_minari_export_opens_in_minari_and_d3rlpy_and_the_iql_peer_reads_it_aligned(tmp_path, monkeypatch):
    """The export is what a Minari or d3rlpy user opens: `minari.load_dataset` gives every step and
    `recover_environment()` the env it came from (the same first observation at the episode's seed); d3rlpy's
    `get_minari` returns that env too. Its dataset keeps each episode's final observation (Minari stores T+1), which
    shifts every episode after the first by one step (d3rlpy 2.8.1; the README says so): the iql arm reads the
    Minari folder through dcwm's reader instead, aligned, and trains on it."""
    import d3rlpy
    import minari

    from dcwm_pipeline.collect import CollectConfig, collect
    from dcwm_pipeline.data import open_dataset
    from dcwm_pipeline.data.sources import load_datasets
    from dcwm_pipeline.peers.d3rlpy_peers import mdp_dataset

    result = collect(
        CollectConfig(
            task=TASK,
            policy="scripted",
            episodes=2,
            seed=5,
            epsilon=0.2,
            formats=("hdf5", "minari"),
            out=str(tmp_path),
            name="reach",
            env={"max_env_steps": 60},
        )
    )
    hdf5, folder = result.paths
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(folder.parent))
    with open_dataset(hdf5) as ref:
        ours = [ref.episode(i) for i in range(len(ref))]
    theirs = minari.load_dataset(folder.name)
    for episode, mine in zip(theirs.iterate_episodes(), ours, strict=True):
        assert np.array_equal(episode.observations, mine.observations) and np.array_equal(episode.actions, mine.actions)
    env = theirs.recover_environment()
    assert env.spec.max_episode_steps == 30 and env.observation_space.shape == (39,) and env.action_space.shape == (4,)
    for mine in ours:
        obs, _ = env.reset(seed=mine.info["seed"])
        assert np.array_equal(obs, mine.observations[0])  # the same env and protocol: the same start
    for t, action in enumerate(ours[-1].actions):
        obs, reward, terminated, truncated, info = env.step(action)
        assert reward == pytest.approx(ours[-1].rewards[t], rel=1e-5) and "success" in info
    assert truncated and not terminated and np.array_equal(obs, ours[-1].observations[-1])

    shifted, their_env = d3rlpy.datasets.get_minari(folder.name)
    assert their_env.spec.max_episode_steps == 30 and their_env.reset(seed=ours[0].info["seed"])[0].shape == (39,)
    first, second = shifted.episodes
    assert np.array_equal(first.observations, ours[0].observations[:-1])
    assert np.array_equal(second.observations[0], ours[0].observations[-1])  # the first episode's final observation

    data = mdp_dataset(load_datasets([folder], expect_env=TASK).episodes)  # what the iql and calql arms train on
    for episode, mine in zip(data.episodes, ours, strict=True):
        assert np.array_equal(episode.observations, mine.observations[:-1]) and np.array_equal(
            episode.actions, mine.actions
        )
    iql = d3rlpy.algos.IQLConfig(batch_size=32).create(device="cpu:0")
    iql.fit(
        data,
        n_steps=20,
        n_steps_per_epoch=20,
        show_progress=False,
        save_interval=10**9,
        experiment_name="minari",
        logger_adapter=d3rlpy.logging.NoopAdapterFactory(),
    )
    assert iql.predict(obs[None]).shape == (1, 4)
