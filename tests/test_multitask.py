"""One world model for many tasks: datasets of several MetaWorld tasks pretrain one agent conditioned on a learned task
embedding; its checkpoint records the task vocabulary; it acts, is evaluated and is fine-tuned for one task at a time,
and a task it never saw gets a new embedding row. One task's datasets still train the agent without any embedding."""

import json
import shutil
from pathlib import Path

import numpy as np
import pytest
import torch
import yaml
from conftest import TINY, assert_user_error, invoke, make_episode
from safetensors.torch import load_file

from dcwm_pipeline.agent import DCWMAgent, agent_config
from dcwm_pipeline.agent.checkpoint import FORMAT_VERSION, read_checkpoint_info
from dcwm_pipeline.agent.tasks import TaskEntry, TaskVocabulary
from dcwm_pipeline.collect import CollectConfig, collect
from dcwm_pipeline.data.replay import ReplayBuffer, TaskMixture
from dcwm_pipeline.errors import DcwmError

FORMAT1 = Path(__file__).parent / "fixtures" / "checkpoint_format1"
TASKS = ("mw/reach-v3", "mw/push-v3")
FAST = ("--preset", "tiny", "--recipe", "paper", "--eval-every", 10, "--log-every", 10)  # no policy-only phase


@pytest.fixture(scope="module")
def task_data(tmp_path_factory) -> dict[str, Path]:
    """3 scripted episodes of each of two MetaWorld tasks, and 2 of a third one kept out of pretraining."""
    out = tmp_path_factory.mktemp("mt_data")
    paths = {}
    for task, seed, episodes in ((*TASKS[:1], 0, 3), (TASKS[1], 50, 3), ("mw/button-press-v3", 90, 2)):
        paths[task] = collect(CollectConfig(task=task, episodes=episodes, seed=seed, out=str(out))).paths[0]
    return paths


@pytest.fixture(scope="module")
def two_task_run(task_data, tmp_path_factory) -> Path:
    run = tmp_path_factory.mktemp("mt_runs") / "two"
    result = invoke(
        "pretrain",
        "--dataset",
        task_data[TASKS[0]],
        "--dataset",
        task_data[TASKS[1]],
        *FAST,
        "--steps",
        20,
        "--out",
        run,
    )
    assert result.returncode == 0, result.stderr
    assert "on 2 tasks" in result.stdout and f"{TASKS[1]}: held-out next-code accuracy" in result.stdout
    return run


def tiny_vocabulary(*ids: str, dim: int = 8) -> TaskVocabulary:
    return TaskVocabulary(tuple(TaskEntry(t, 39, 4, 100) for t in ids), dim)


# ---- pretraining ------------------------------------------------------------------------------------


def test_a_two_task_pretrain_records_its_vocabulary_and_learns_one_embedding(two_task_run):
    info = read_checkpoint_info(two_task_run)
    assert info.tasks.ids == TASKS and info.own_tasks == TASKS and info.tasks.embedding_dim == 64
    assert [e.transitions for e in info.tasks.entries] == [200, 200]  # 2 of each task's 3 episodes train, 1 is held out
    assert all((e.obs_dim, e.act_dim) == (39, 4) for e in info.tasks.entries)
    state = json.loads((info.path / "state.json").read_text())
    assert state["format_version"] == FORMAT_VERSION == 3 and state["tasks"]["vocabulary"][1]["id"] == TASKS[1]
    assert yaml.safe_load((info.path / "config.yaml").read_text())["tasks"] == state["tasks"]
    weights = load_file(str(info.path / "model.safetensors"))
    assert weights["task_emb.weight"].shape == (2, 64)
    assert weights["encoder.0.weight"].shape[1] == 39 + 64  # every head reads the embedding: the encoder, …
    assert weights["actor.0.weight"].shape[1] == weights["actor_target.0.weight"].shape[1]
    per_task = json.loads((two_task_run / "heldout_per_task.json").read_text())
    assert list(per_task) == list(TASKS) and all(0 <= v["heldout_next_code_acc"] <= 1 for v in per_task.values())
    run_config = yaml.safe_load((two_task_run / "config.yaml").read_text())
    assert len(run_config["heldout_episodes"]) == 2  # one of each task's


def test_one_tasks_datasets_build_no_embedding_and_the_format_of_before(task_data, tmp_path):
    # the fixture's heads: an obs_actor too
    result = invoke(
        "pretrain",
        "--dataset",
        task_data[TASKS[0]],
        *FAST,
        "--set",
        "prior_input=obs",
        "--steps",
        2,
        "--out",
        tmp_path / "one",
    )
    assert result.returncode == 0, result.stderr
    info = read_checkpoint_info(tmp_path / "one")
    assert info.tasks is None and info.own_tasks == (TASKS[0],)
    state = json.loads((info.path / "state.json").read_text())
    assert state["format_version"] == 2 and "tasks" not in state
    assert set(load_file(str(info.path / "model.safetensors"))) == set(load_file(str(FORMAT1 / "model.safetensors")))


def test_balanced_sampling_gives_every_task_its_share_whatever_its_size():
    cfg = agent_config(TINY)
    buffers = []
    for task, episodes in enumerate((1, 4, 12)):  # 1 : 4 : 12 episodes of 20 steps
        buf = ReplayBuffer(3, 2, cfg.horizon, cfg.n_step, cfg.gamma, task)
        for i in range(episodes):
            buf.add(make_episode(T=20, seed=100 * task + i))
        buffers.append(buf)
    rng = np.random.default_rng(0)
    balanced = TaskMixture(buffers)
    counts = np.zeros(3, int)
    for _ in range(300):
        batch = balanced.sample(32, rng)
        per_batch = np.bincount(batch.task, minlength=3)
        assert per_batch.sum() == 32 and per_batch.min() >= 10 and per_batch.max() <= 11  # 32 = 10 + 11 + 11
        assert set(batch.best_return[batch.task == 0]) == {buffers[0].best_return}  # each row its own task's best
        counts += per_batch
    assert abs(counts - 3200).max() < 150  # the leftover row goes to each task alike
    proportional = TaskMixture(buffers, "proportional")
    counts = sum(np.bincount(proportional.sample(34, rng).task, minlength=3) for _ in range(100))
    np.testing.assert_allclose(counts / counts.sum(), np.array([1, 4, 12]) / 17, atol=0.01)
    assert list(TaskMixture(buffers).shares(34, rng)) in ([12, 11, 11], [11, 12, 11], [11, 11, 12])


def test_a_mixture_batch_is_each_tasks_own_slices_gathered_at_once():
    """The mixture pools its buffers (one gather per batch, whatever the number of tasks): each row is a slice of
    its own task's buffer, with that buffer's n-step target, episode return and best return."""
    cfg = agent_config(TINY)
    buffers = []
    for task in range(3):
        buf = ReplayBuffer(3, 2, cfg.horizon, cfg.n_step, cfg.gamma, task)
        for i in range(2 + task):
            buf.add(make_episode(T=20, seed=50 * task + i))
        buffers.append(buf)
    mixture = TaskMixture(buffers, "proportional")
    batch = mixture.sample(64, np.random.default_rng(1))
    for k, buf in enumerate(buffers):
        buf._consolidate()
        own = buf.arrays.gather(np.arange(buf.arrays.num_slices), cfg.horizon)  # every slice the buffer holds
        for row in np.flatnonzero(batch.task == k):
            hit = np.flatnonzero((own.obs == batch.obs[row]).all(axis=(1, 2)))
            assert len(hit) == 1, (k, row)
            for name in ("actions", "rewards", "nstep_return", "nstep_discount", "nstep_obs", "episode_return"):
                np.testing.assert_array_equal(getattr(own, name)[hit[0]], getattr(batch, name)[row], err_msg=name)
            assert batch.best_return[row] == buf.best_return
    buffers[0].add(make_episode(T=20, seed=999))  # a buffer that grows is pooled again
    assert mixture.sample(8, np.random.default_rng(2)).obs.shape == (8, cfg.horizon + 1, 3)
    assert mixture._pooled.num_slices == mixture.num_slices


# ---- the agent and its save format ------------------------------------------------------------------


def test_the_vocabulary_round_trips_through_save_and_load_and_each_task_acts_through_its_embedding(tmp_path):
    agent = DCWMAgent(39, 4, agent_config(TINY), "cpu", seed=3, tasks=tiny_vocabulary(*TASKS))
    obs = np.random.default_rng(0).normal(size=(2, 39)).astype(np.float32)
    ckpt = agent.save(tmp_path / "run", 5, TASKS[0])
    again = DCWMAgent.load(tmp_path / "run", "cpu")
    assert again.tasks == agent.tasks and read_checkpoint_info(ckpt).tasks == agent.tasks
    for task in TASKS:
        np.testing.assert_array_equal(
            again.act(obs, mode="policy", task=task), agent.act(obs, mode="policy", task=task)
        )
    assert not np.allclose(again.act(obs, mode="policy", task=0), again.act(obs, mode="policy", task=1))
    again.generator.manual_seed(1)
    planned = again.act(obs[0], task=TASKS[1])
    assert planned.shape == (4,) and np.abs(planned).max() <= 1
    with pytest.raises(DcwmError, match="learned 2 tasks .*say which one"):
        again.act(obs, mode="policy")
    with pytest.raises(DcwmError, match="mw/hammer-v3 is not one of the agent's 2 tasks"):
        again.act(obs, mode="policy", task="mw/hammer-v3")


def test_a_task_not_in_the_vocabulary_gets_a_new_row_at_the_mean_and_only_the_embedding_changes_shape(tmp_path):
    agent = DCWMAgent(39, 4, agent_config(TINY), "cpu", seed=0, tasks=tiny_vocabulary(*TASKS))
    obs = torch.zeros(2, 39)
    agent.model.encode(obs, torch.tensor([0, 1]))  # a lookup renormalises the rows it reads (max_norm 1)
    before = {k: v.clone() for k, v in agent.model.state_dict().items()}
    agent.wm_optim.state[agent.model.task_emb.weight] = {
        "step": torch.tensor(3.0),
        "exp_avg": torch.ones(2, 8),
        "exp_avg_sq": torch.ones(2, 8),
    }
    assert agent.add_task("mw/button-press-v3", "mean") == 2 and agent.add_task(TASKS[1], "mean") == 1
    after = agent.model.state_dict()
    changed = [k for k in after if after[k].shape != before[k].shape]
    assert changed == ["task_emb.weight"] and after["task_emb.weight"].shape == (3, 8)
    assert all(torch.equal(after[k], before[k]) for k in after if k != "task_emb.weight")
    rows = before["task_emb.weight"]
    torch.testing.assert_close(after["task_emb.weight"][2], rows.mean(0))  # both rows were looked up: norm ≤ 1 already
    state = agent.wm_optim.state[agent.model.task_emb.weight]
    assert state["exp_avg"].shape == (3, 8) and not state["exp_avg"][2].any() and state["exp_avg"][:2].all()
    assert agent.tasks.ids == (*TASKS, "mw/button-press-v3") and agent.tasks.entries[2].transitions == 0
    agent.act(np.zeros(39, np.float32), task="mw/button-press-v3")  # plans through the grown model
    again = DCWMAgent.load(agent.save(tmp_path / "grown", 1, "mw/button-press-v3"), "cpu")
    assert again.tasks == agent.tasks


def test_a_new_task_row_can_start_at_a_random_unit_row_drawn_from_the_seed():
    rows = []
    for seed in (4, 4, 5):
        agent = DCWMAgent(39, 4, agent_config(TINY), "cpu", seed=0, tasks=tiny_vocabulary(*TASKS))
        learned = agent.model.task_emb.weight[:2].detach().clone()
        assert agent.add_task("mw/button-press-v3", "random", seed) == 2
        weight = agent.model.task_emb.weight.detach()
        torch.testing.assert_close(weight[:2], learned)
        rows.append(weight[2])
    torch.testing.assert_close(rows[0].norm(), torch.tensor(1.0))
    torch.testing.assert_close(rows[0], rows[1])
    assert not torch.allclose(rows[0], rows[2]) and not torch.allclose(rows[0], learned.mean(0))
    with pytest.raises(DcwmError, match="starts at 'mean' or 'random', got 'zero'"):
        agent.add_task("mw/hammer-v3", "zero")


def test_a_format1_checkpoint_still_loads_and_acts_without_a_task():
    agent = DCWMAgent.load(FORMAT1, "cpu")
    assert agent.tasks is None and agent.model.task_emb is None
    obs = np.zeros(39, np.float32)
    np.testing.assert_array_equal(agent.act(obs, mode="policy"), agent.act(obs, mode="policy", task="mw/anything-v3"))


# ---- evaluate and fine-tune per task ----------------------------------------------------------------


def test_evaluate_runs_every_task_of_a_multi_task_checkpoint_into_one_eval_info(two_task_run, tmp_path):
    result = invoke(
        "evaluate", "--checkpoint", two_task_run, "--episodes", 2, "--batch-envs", 2, "--out", tmp_path / "ev"
    )
    assert result.returncode == 0, result.stderr
    assert "mean of 2 tasks (mppi), 4 episodes" in result.stdout and f"{TASKS[1]}: success_any" in result.stdout
    data = json.loads((tmp_path / "ev" / "eval_info.json").read_text())
    assert data["tasks"] == list(TASKS) and list(data["by_task"]) == list(TASKS)
    assert [e["task"] for e in data["episodes"]] == [TASKS[0]] * 2 + [TASKS[1]] * 2
    assert [(t["task_group"], t["task_id"], t["task"]) for t in data["per_task"]] == [(t, 0, t) for t in TASKS]
    assert list(data["per_group"]) == list(TASKS) and data["overall"]["n_episodes"] == 4
    assert all(len(t["metrics"]["successes"]) == 2 for t in data["per_task"])
    assert set(data["by_task"][TASKS[0]]["baselines"]) == {"prior policy", "scripted expert"}
    assert data["baselines"]["scripted expert"]["tasks"] == 2 and data["aggregate"]["tasks"] == 2
    # one task of it: the single-task layout, the same episodes as in the run of both
    one = invoke(
        "evaluate",
        "--checkpoint",
        two_task_run,
        "--task",
        TASKS[1],
        "--episodes",
        2,
        "--no-baselines",
        "--out",
        tmp_path / "one",
    )
    assert one.returncode == 0, one.stderr
    single = json.loads((tmp_path / "one" / "eval_info.json").read_text())
    assert single["task"] == TASKS[1] and single["per_task"][0]["task_group"] == TASKS[1]
    assert [e["return"] for e in single["episodes"]] == pytest.approx(
        [e["return"] for e in data["episodes"][2:]], rel=1e-4
    )


def test_a_reference_policy_evaluates_a_metaworld_task_set_as_one_lerobot_group(tmp_path):
    result = invoke("evaluate", "--policy", "random", "--tasks", "mt10", "--episodes", 1, "--out", tmp_path / "ev")
    assert result.returncode == 0, result.stderr
    data = json.loads((tmp_path / "ev" / "eval_info.json").read_text())
    assert len(data["tasks"]) == 10 and list(data["per_group"]) == ["mt10"]
    assert [t["task_id"] for t in data["per_task"]] == list(range(10)) and data["per_group"]["mt10"]["n_episodes"] == 10


def test_finetune_for_a_new_task_grows_the_vocabulary_and_mixes_its_few_shot_episodes(
    two_task_run, task_data, tmp_path
):
    new = "mw/button-press-v3"
    result = invoke(
        "finetune",
        "--checkpoint",
        two_task_run,
        "--task",
        new,
        "--dataset",
        task_data[new],
        "--steps",
        200,
        "--eval-every",
        200,
        "--eval-episodes",
        1,
        "--out",
        tmp_path / "ft",
    )
    assert result.returncode == 0, result.stderr
    assert f"{new} is not among the 2 tasks" in result.stdout
    info = read_checkpoint_info(tmp_path / "ft")
    assert info.tasks.ids == (*TASKS, new) and info.env_id == new and info.own_tasks == (new,)
    # its lineage: the pretraining data, then the few shots
    assert [d["env_id"] for d in info.datasets] == [
        *TASKS,
        new,
    ]
    pretrained = load_file(str(read_checkpoint_info(two_task_run).path / "model.safetensors"))
    tuned = load_file(str(info.path / "model.safetensors"))
    assert [k for k in tuned if tuned[k].shape != pretrained[k].shape] == ["task_emb.weight"]
    assert tuned["task_emb.weight"].shape == (3, 64)
    more = invoke(
        "finetune",
        "--checkpoint",
        two_task_run,
        "--task",
        new,
        "--dataset",
        task_data[new],
        "--steps",
        400,
        "--eval-every",
        200,
        "--eval-episodes",
        1,
        "--out",
        tmp_path / "ft",
        "--resume",
    )
    assert more.returncode == 0, more.stderr  # the grown vocabulary is the run's: it resumes
    assert read_checkpoint_info(tmp_path / "ft").extra["env_steps"] == 400
    # a task it learned: no new row, and the fine-tuned checkpoint evaluates for it by default
    seen = invoke(
        "finetune",
        "--checkpoint",
        two_task_run,
        "--task",
        TASKS[1],
        "--steps",
        200,
        "--eval-every",
        200,
        "--eval-episodes",
        1,
        "--out",
        tmp_path / "seen",
    )
    assert seen.returncode == 0, seen.stderr
    assert read_checkpoint_info(tmp_path / "seen").tasks.ids == TASKS
    ev = invoke(
        "evaluate", "--checkpoint", tmp_path / "seen", "--episodes", 1, "--no-baselines", "--out", tmp_path / "ev"
    )
    assert ev.returncode == 0 and json.loads((tmp_path / "ev" / "eval_info.json").read_text())["task"] == TASKS[1]


# ---- bad input: one line, exit 2 ------------------------------------------------------------------


def test_a_damaged_vocabulary_is_one_line(two_task_run, tmp_path):
    import shutil

    def damaged(name, change):
        ckpt = tmp_path / name
        shutil.copytree(read_checkpoint_info(two_task_run).path, ckpt)
        state = json.loads((ckpt / "state.json").read_text())
        change(state)
        (ckpt / "state.json").write_text(json.dumps(state))
        return ckpt

    cases = [
        (lambda s: s["tasks"]["vocabulary"][1].update(obs_dim=12), "has sizes (obs 12, action 4), the agent (obs 39"),
        (lambda s: s["tasks"]["vocabulary"][1].update(id=TASKS[0]), "names a task twice"),
        (lambda s: s["tasks"].update(vocabulary=[]), "must be a list of 1 to"),
        (lambda s: s["tasks"].update(embedding_dim=32), "cannot load checkpoint"),
        (lambda s: s["tasks"]["vocabulary"].pop(), "cannot load checkpoint"),
        (lambda s: s.update(format_version=2), "a vocabulary is format 3"),
    ]
    for i, (change, fragment) in enumerate(cases):
        ckpt = damaged(f"c{i}", change)
        assert_user_error(
            invoke(
                "evaluate",
                "--checkpoint",
                ckpt,
                "--task",
                TASKS[0],
                "--episodes",
                1,
                "--no-baselines",
                "--out",
                tmp_path / f"e{i}",
            ),
            fragment,
        )


def test_datasets_of_sizes_that_cannot_be_mixed_are_refused_naming_them(task_data, tmp_path):
    dmc = collect(CollectConfig(task="dmc/cartpole-swingup", policy="random", episodes=1, out=str(tmp_path))).paths[0]
    result = invoke(
        "pretrain", "--dataset", task_data[TASKS[0]], "--dataset", dmc, *FAST, "--steps", 2, "--out", tmp_path / "r"
    )
    assert_user_error(result, "datasets of different observation or action sizes cannot be mixed")
    assert str(dmc) in result.stderr and "dmc/cartpole-swingup: obs 5, action 1" in result.stderr
    assert "mw/reach-v3: obs 39, action 4" in result.stderr and not (tmp_path / "r").exists()
    assert_user_error(
        invoke(
            "pretrain",
            "--dataset",
            task_data[TASKS[0]],
            "--dataset",
            task_data[TASKS[1]],
            "--task-sampling",
            "by-size",
            "--out",
            tmp_path / "s",
        ),
        "--task-sampling must be one of balanced, proportional",
    )


def test_tasks_a_checkpoint_cannot_act_for_are_one_line(two_task_run, task_data, tmp_path):
    assert_user_error(
        invoke(
            "evaluate", "--checkpoint", two_task_run, "--tasks", "mw/reach-v3,mw/not-a-task-v3", "--out", tmp_path / "a"
        ),
        "unknown task 'mw/not-a-task-v3'",
    )
    assert_user_error(
        invoke(
            "evaluate", "--checkpoint", two_task_run, "--tasks", "mw/reach-v3,mw/hammer-v3", "--out", tmp_path / "b"
        ),
        "learned 2 tasks, not mw/hammer-v3",
    )
    assert_user_error(
        invoke("evaluate", "--checkpoint", two_task_run, "--tasks", "mt11", "--out", tmp_path / "c"),
        "unknown task or task set 'mt11'",
    )
    assert_user_error(
        invoke(
            "evaluate", "--checkpoint", two_task_run, "--task", TASKS[0], "--tasks", TASKS[1], "--out", tmp_path / "d"
        ),
        "either --task (one task) or --tasks",
    )
    assert_user_error(
        invoke("evaluate", "--checkpoint", FORMAT1, "--tasks", "mw/reach-v3,mw/push-v3", "--out", tmp_path / "e"),
        "learned one task (mw/reach-v3), not mw/push-v3",
    )
    assert_user_error(
        invoke("finetune", "--checkpoint", two_task_run, "--steps", 10, "--out", tmp_path / "f"),
        "learned 2 tasks (mw/reach-v3, mw/push-v3): give --task",
    )
    assert_user_error(
        invoke(
            "finetune",
            "--checkpoint",
            two_task_run,
            "--task",
            TASKS[0],
            "--dataset",
            task_data[TASKS[1]],
            "--steps",
            10,
            "--out",
            tmp_path / "g",
        ),
        "is from mw/push-v3, expected mw/reach-v3",
    )
    assert_user_error(
        invoke(
            "finetune",
            "--checkpoint",
            two_task_run,
            "--task",
            "mw/hammer-v3",
            "--new-task-embedding",
            "zero",
            "--steps",
            10,
            "--out",
            tmp_path / "g",
        ),
        "--new-task-embedding must be one of mean, random, got 'zero'",
    )
    assert_user_error(
        invoke(
            "collect",
            "--task",
            "mw/hammer-v3",
            "--policy",
            f"agent:{two_task_run}",
            "--episodes",
            1,
            "--out",
            tmp_path / "h",
        ),
        "learned 2 tasks, not mw/hammer-v3",
    )
    assert not any((tmp_path / n).exists() for n in "abcdefgh")


# ---- in a sweep ---------------------------------------------------------------------------------------

MT_SWEEP = {
    "tasks": list(TASKS),
    "seeds": [0],
    "preset": "tiny",
    "recipe": "paper",
    "retries": 0,
    "collect": {"episodes": 2},
    "pretrain": {"multitask": True, "steps": 10},
    "finetune": {"steps": 200, "eval_every": 200, "eval_episodes": 1, "checkpoint_every": 200},
    "evaluate": {"episodes": 1, "baselines": False},
    "arms": ["default", "offline"],
}


def test_a_multitask_sweep_pretrains_once_per_seed_after_every_tasks_collect():
    from dcwm_pipeline.sweep.spec import build_spec, extra_upstreams, load_spec, plan

    spec = build_spec(MT_SWEEP)
    pairs = [
        (j.key, u.key if u else None, [e.key for e in extra_upstreams(spec, j, None)]) for j, u in plan(spec, None)
    ]
    assert pairs[:3] == [
        ("mw/reach-v3/0/collect", None, []),
        ("mw/push-v3/0/collect", None, []),
        ("mw/multitask/0/pretrain", "mw/reach-v3/0/collect", ["mw/push-v3/0/collect"]),
    ]
    assert {k: u for k, u, _ in pairs[3:]} == {
        "mw/reach-v3/0/finetune": "mw/multitask/0/pretrain",
        "mw/reach-v3/0/evaluate": "mw/reach-v3/0/finetune",
        "mw/reach-v3/0/evaluate-offline": "mw/multitask/0/pretrain",
        "mw/push-v3/0/finetune": "mw/multitask/0/pretrain",
        "mw/push-v3/0/evaluate": "mw/push-v3/0/finetune",
        "mw/push-v3/0/evaluate-offline": "mw/multitask/0/pretrain",
    }
    mt10 = load_spec(Path(__file__).parents[1] / "configs" / "sweep" / "mt10.yaml", {})
    assert len(mt10.tasks) == 10 and mt10.multitask and sum(j.stage == "pretrain" for j, _ in plan(mt10, None)) == 1
    for bad, message in (
        ({"multitask": "yes"}, "pretrain.multitask must be true or false"),
        ({"multitask": True, "task_sampling": "by-size"}, "task-sampling must be one of"),
    ):
        with pytest.raises(DcwmError, match=message):
            build_spec({**MT_SWEEP, "pretrain": bad})
    with pytest.raises(DcwmError, match="tasks of one suite"):
        build_spec({**MT_SWEEP, "tasks": ["mw/reach-v3", "dmc/walker-walk"]})


@pytest.mark.slow
def test_a_multitask_sweep_runs_and_reports_each_task_from_the_shared_pretrain(tmp_path):
    from dcwm_pipeline.sweep.report import build_report, job_seconds, write_report
    from dcwm_pipeline.sweep.runner import run_sequential
    from dcwm_pipeline.sweep.spec import build_spec

    run = run_sequential(build_spec(MT_SWEEP), tmp_path / "mt")
    assert [j.state for j in run.jobs] == ["done"] * 9, [(j.job.key, j.state, j.error) for j in run.jobs]
    pre = json.loads((tmp_path / "mt" / "mw" / "multitask" / "0" / "pretrain" / "done").read_text())
    assert pre["result"]["tasks"] == list(TASKS) and len(pre["upstreams"]) == 2
    assert read_checkpoint_info(pre["result"]["run_dir"]).tasks.ids == TASKS
    for task in TASKS:
        ft = read_checkpoint_info(tmp_path / "mt" / task / "0" / "finetune")
        assert ft.env_id == task and ft.tasks.ids == TASKS
        ev = json.loads((tmp_path / "mt" / task / "0" / "evaluate-offline" / "done").read_text())
        assert ev["result"]["checkpoint"] == pre["result"]["run_dir"]
    report = write_report(build_report(tmp_path / "mt"))
    assert [r["task"] for r in report.rows] == sorted(TASKS) and not report.missing

    # Against another folder of the same tasks and seeds (here the same jobs copied): its arms join as ARM@NAME
    shutil.copytree(tmp_path / "mt", tmp_path / "mt-again")
    own = (tmp_path / "mt" / "report" / "arms.csv").read_text()
    both = write_report(build_report(tmp_path / "mt", [tmp_path / "mt-again"]))
    a = both.arms
    assert a.names == ["offline", "offline@mt-again", "default", "default@mt-again"], a.names
    for row in a.rows:
        for m in ("success_any", "success_final", "final_return"):
            assert (
                row[f"default@mt-again.{m}"] == row[f"default.{m}"]
                and row[f"offline@mt-again.{m}"] == row[f"offline.{m}"]
            )
    assert a.improvement["default@mt-again.success_any"] == 0.5  # the same runs: neither improves on the other
    jobs = [json.loads(p.read_text()) for p in (tmp_path / "mt").glob("*/*/*/*/done")]
    # the shared pretrain counted once
    data = sum(job_seconds(r) for r in jobs if r["stage"] in ("collect", "pretrain")) / 60
    assert a.minutes["collect+pretrain"] == pytest.approx(data) and a.minutes[
        "collect+pretrain@mt-again"
    ] == pytest.approx(data)
    tuned = sum(job_seconds(r) for r in jobs if r["stage"] == "finetune" or r["dir"].endswith("/evaluate")) / 60
    assert a.minutes["default"] == pytest.approx(tuned) and list(a.minutes)[:2] == [
        "collect+pretrain",
        "collect+pretrain@mt-again",
    ]
    assert both.folder == tmp_path / "mt" / "report" / "against-mt-again" and (both.folder / "arms.csv").is_file()
    assert (tmp_path / "mt" / "report" / "arms.csv").read_text() == own  # the folder's own report untouched
    res = invoke("sweep", "report", tmp_path / "mt", "--against", tmp_path / "mt-again")
    assert res.returncode == 0 and "default@mt-again" in res.stdout and "job core-minutes" in res.stdout, res.stdout
    assert_user_error(
        invoke("sweep", "report", tmp_path / "mt", "--against", tmp_path / "nowhere"), "sweep folder not found"
    )
    (tmp_path / "other").mkdir()
    shutil.copytree(tmp_path / "mt", tmp_path / "other" / "mt")
    assert_user_error(
        invoke("sweep", "report", tmp_path / "mt", "--against", tmp_path / "other" / "mt"), "different names"
    )


@pytest.mark.slow
def test_a_sweep_from_a_multitask_checkpoint_fine_tunes_a_new_task_on_its_own_few_shot_collect(two_task_run, tmp_path):
    """ML10's few-shot protocol as one sweep: --checkpoint <multi-task agent>, stages collect,finetune,evaluate: each
    task's collected episodes join its fine-tune's batches (finetune --dataset); the from-scratch arm gets none."""
    from dcwm_pipeline.sweep.runner import run_sequential
    from dcwm_pipeline.sweep.spec import build_spec, job_options, plan

    new = "mw/button-press-v3"
    spec = build_spec(
        {
            "tasks": [new],
            "seeds": [0],
            "stages": ["collect", "finetune", "evaluate"],
            "retries": 0,
            "checkpoint": str(two_task_run),
            "collect": {"episodes": 2},
            "finetune": {"steps": 200, "eval_every": 200, "eval_episodes": 1, "checkpoint_every": 200},
            "evaluate": {"episodes": 1, "baselines": False},
            "arms": {
                "default": None,
                "scratch": {"from_scratch": True, "finetune": {"recipe": "paper", "preset": "tiny"}},
            },
        }
    )
    k = f"{new}/0/"
    jobs = {j.key: (u.key if u else None, job_options(spec, j, u)) for j, u in plan(spec, tmp_path / "sw")}
    assert jobs[k + "finetune"][0] == k + "collect" and jobs[k + "finetune"][1]["checkpoint"] == str(
        two_task_run.resolve()
    )
    assert jobs[k + "finetune-scratch"][0] is None and "checkpoint" not in jobs[k + "finetune-scratch"][1]
    run = run_sequential(spec, tmp_path / "sw")
    assert [j.state for j in run.jobs] == ["done"] * 5, [(j.job.key, j.state, j.error) for j in run.jobs]
    collected = json.loads((tmp_path / "sw" / k / "collect" / "done").read_text())["result"]["datasets"]
    info = read_checkpoint_info(tmp_path / "sw" / k / "finetune")
    assert info.tasks.ids == (*TASKS, new) and [d["env_id"] for d in info.datasets] == [*TASKS, new]
    assert [d["path"] for d in info.datasets][-1] == collected[0]  # the few shots are the sweep's own collect
    assert read_checkpoint_info(tmp_path / "sw" / k / "finetune-scratch").datasets == []


def test_the_ml10_sweep_file_runs_each_test_task_three_ways(two_task_run):
    """configs/sweep/ml10.yaml: ML10's 5 test tasks; from a given agent with the few shots (a; its new embedding row
    at the mean or at random) and from scratch (c); with a pretrain of their own on the same episodes (b)."""
    from dcwm_pipeline.envs.task_sets import resolve_tasks
    from dcwm_pipeline.sweep.spec import load_spec, plan

    ml10 = Path(__file__).parents[1] / "configs" / "sweep" / "ml10.yaml"
    given = load_spec(ml10, {"checkpoint": str(two_task_run)})
    assert given.tasks == resolve_tasks(["ml10-test"]) and len(given.tasks) == 5
    assert {(j.stage, j.arm, u.stage if u else None) for j, u in plan(given, None)} == {
        ("collect", "default", None),
        ("finetune", "default", "collect"),
        ("finetune", "random-embedding", "collect"),
        ("finetune", "scratch", None),
    }
    single = load_spec(ml10, {"stages": "collect,pretrain,finetune", "arms": "default"})
    assert {(j.stage, u.stage if u else None) for j, u in plan(single, None)} == {
        ("collect", None),
        ("pretrain", "collect"),
        ("finetune", "pretrain"),
    }
    # --arms picks the file's own arms by name, with the file's settings, beside built-in ones
    picked = load_spec(ml10, {"checkpoint": str(two_task_run), "arms": "random-embedding,offline"})
    assert [a.name for a in picked.arms] == ["random-embedding", "offline"]
    assert picked.arm("random-embedding").finetune_options == {"new_task_embedding": "random"}
    with pytest.raises(
        DcwmError, match="unknown arm 'nope': the sweep file defines default, random-embedding, scratch"
    ):
        load_spec(ml10, {"checkpoint": str(two_task_run), "arms": "default,nope"})
