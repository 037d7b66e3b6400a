"""The speed paths compute what the plain formulas do: fused softmax expectations, the cross-entropy, the
straight-through Gumbel sample, Mish, metrics-free updates and the bf16 planner (issue 15's "learning unchanged")."""

import numpy as np
import pytest
import torch
import torch.nn.functional as F

from dcwm_pipeline.agent import DCWMAgent, load_agent_config
from dcwm_pipeline.agent.model.layers import mish
from dcwm_pipeline.agent.model.world_model import (
    WorldModel,
    bf16_is_fast,
    code_accuracy,
    code_cross_entropy,
    fast_softmax,
)
from dcwm_pipeline.data.episode import Episode
from dcwm_pipeline.data.replay import ReplayBuffer


def _agent(preset="tiny", seed=0, **overrides):
    return DCWMAgent(39, 4, load_agent_config(preset, overrides), "cpu", seed=seed)


def _buffer(cfg, seed=0):
    rng = np.random.default_rng(seed)
    buf = ReplayBuffer(39, 4, cfg.horizon, cfg.n_step, cfg.gamma)
    for _ in range(4):
        trunc = np.zeros(60, bool)
        trunc[-1] = True
        buf.add(
            Episode(
                rng.normal(size=(61, 39)).astype(np.float32),
                rng.uniform(-1, 1, (60, 4)).astype(np.float32),
                rng.uniform(0, 10, 60).astype(np.float32),
                np.zeros(60, bool),
                trunc,
                np.zeros(60, bool),
            )
        )
    return buf


@pytest.mark.parametrize("scale", [1.0, 30.0, 200.0])
def test_fused_expectations_equal_softmax_then_matmul_even_where_rows_underflow(scale):
    """At scale 200 some positions' logits lie far below the sample's max: the per-row fallback keeps them exact."""
    m = _agent().model
    logits = torch.randn(6, 8, 15) * scale
    logits[0, 3] -= 500.0  # one row entirely > 69 below every other: exp(x − sample max) would underflow to 0
    probs = torch.softmax(logits, -1)
    torch.testing.assert_close(m.expected_codes(logits), probs @ m.fsq.codebook)
    torch.testing.assert_close(fast_softmax(logits), probs)
    target = torch.randint(0, 15, (6, 8))
    torch.testing.assert_close(
        code_cross_entropy(logits, target), F.cross_entropy(logits.reshape(-1, 15), target.reshape(-1))
    )
    assert float(code_accuracy(logits, target)) == pytest.approx(float((logits.argmax(-1) == target).float().mean()))
    for encoding in ("label", "onehot"):
        e = _agent(encoding=encoding).model
        torch.testing.assert_close(e.expected_features_of(logits), e.expected_features(probs))


def test_cross_entropy_gradient_is_softmax_minus_onehot():
    logits = (torch.randn(5, 8, 15) * 10).requires_grad_()
    target = torch.randint(0, 15, (5, 8))
    code_cross_entropy(logits, target).backward()
    expected = (torch.softmax(logits.detach(), -1) - F.one_hot(target, 15)) / target.numel()
    torch.testing.assert_close(logits.grad, expected)


def _textbook_sample(model, logits, generator=None):
    """The straight-through Gumbel-softmax of the paper's formula: g = −ln(−ln u), one_hot(argmax) − soft + soft."""
    u = torch.rand(logits.shape, generator=generator, device=logits.device).clamp_(1e-10, 1 - 1e-7)
    soft = torch.softmax((logits - torch.log(-torch.log(u))) / model.cfg.gumbel_tau, -1)
    hard = F.one_hot(soft.argmax(-1), logits.shape[-1]).to(logits.dtype)
    return (hard - soft.detach() + soft) @ model.fsq.codebook


@pytest.mark.parametrize("tau", [1.0, 0.5])
def test_gumbel_sample_is_the_hard_code_with_the_relaxed_samples_gradient(tau):
    m = _agent(gumbel_tau=tau).model
    logits = torch.randn(4, 8, 15, requires_grad=True)
    codes = m.sample_codes(logits, torch.Generator().manual_seed(3))
    reference = _textbook_sample(m, logits, torch.Generator().manual_seed(3))  # the same uniforms
    torch.testing.assert_close(codes, reference)
    w = torch.randn_like(codes)
    (grad,) = torch.autograd.grad((codes * w).sum(), logits)
    (expected,) = torch.autograd.grad((reference * w).sum(), logits)
    torch.testing.assert_close(grad, expected)


def test_gumbel_samples_follow_the_softmax():
    """100,000 draws at each of two positions: each code's frequency is its softmax probability (Gumbel-max)."""
    m = _agent().model
    logits = torch.tensor([[0.0, 1.0, 2.0, -1.0] + [-30.0] * 11, [3.0] * 15]).expand(100_000, 2, 15)
    index = m.fsq.codes_to_indices(m.sample_codes(logits, torch.Generator().manual_seed(0)))
    freq = torch.bincount(index[:, 0], minlength=15).float() / len(index)
    torch.testing.assert_close(freq, torch.softmax(logits[0, 0], -1), atol=4e-3, rtol=0)
    torch.testing.assert_close(
        torch.bincount(index[:, 1], minlength=15).float() / len(index), torch.full((15,), 1 / 15), atol=4e-3, rtol=0
    )


def test_mish_matches_torch_in_value_and_gradient():
    x = torch.cat([torch.randn(1000) * 3, torch.tensor([-100.0, -20.0, 0.0, 20.0, 25.0, 100.0])]).requires_grad_()
    g = torch.randn_like(x)
    (ours,) = torch.autograd.grad((mish(x) * g).sum(), x)
    (theirs,) = torch.autograd.grad((F.mish(x) * g).sum(), x)
    torch.testing.assert_close(mish(x), F.mish(x))
    torch.testing.assert_close(ours, theirs)
    with torch.no_grad():
        torch.testing.assert_close(mish(x), F.mish(x))
    assert torch.autograd.gradcheck(mish, (torch.randn(16, dtype=torch.float64, requires_grad=True),))


def test_updates_without_metrics_learn_exactly_the_same():
    """`log=False` skips metrics only: the same seed leaves bit-identical weights, and the logged step still reports."""
    a, b = _agent(seed=4), _agent(seed=4)
    cfg = a.cfg
    buf = _buffer(cfg)
    batches = [buf.sample(cfg.batch_size, np.random.default_rng(i)) for i in range(6)]
    for batch in batches[:-1]:
        a.update(batch)
        assert b.update(batch, log=False) == {}
    metrics_a, metrics_b = a.update(batches[-1]), b.update(batches[-1])
    assert metrics_a == metrics_b and {"consistency_loss", "next_code_acc", "codebook_usage", "actor_loss"} <= set(
        metrics_a
    )
    for (name, pa), pb in zip(a.model.named_parameters(), b.model.parameters()):
        assert torch.equal(pa, pb), name


def test_fast_world_model_loss_learns_what_the_textbook_formulas_do(monkeypatch):
    """Issue 15's "the same seed gives the same metrics": 8 updates on `tiny` with the fused cross-entropy and Gumbel
    sample against the same agent with F.cross_entropy and the textbook sampler (the same random stream): the
    metrics and weights agree to float rounding."""
    import dcwm_pipeline.agent.agent as agent_module

    fast, slow = _agent(seed=5), _agent(seed=5)
    cfg = fast.cfg
    batches = [_buffer(cfg).sample(cfg.batch_size, np.random.default_rng(i)) for i in range(8)]
    fast_metrics = [fast.update(batch) for batch in batches]
    monkeypatch.setattr(
        agent_module,
        "code_cross_entropy",
        lambda logits, target: F.cross_entropy(logits.reshape(-1, logits.shape[-1]), target.reshape(-1)),
    )
    monkeypatch.setattr(WorldModel, "sample_codes", _textbook_sample)
    slow_metrics = [slow.update(batch) for batch in batches]
    for got, expected in zip(fast_metrics, slow_metrics):
        assert got.keys() == expected.keys()
        for key in got:
            assert got[key] == pytest.approx(expected[key], rel=1e-4, abs=1e-5), key
    for (name, pa), pb in zip(fast.model.named_parameters(), slow.model.parameters()):
        torch.testing.assert_close(pa, pb, rtol=1e-4, atol=1e-5, msg=name)


def test_codebook_usage_counts_codes_seen_at_each_position():
    agent = _agent(latent_dim=2)
    batch = _buffer(agent.cfg).sample(agent.cfg.batch_size, np.random.default_rng(0))
    _, metrics = agent.world_model_loss(agent._tensors(batch))
    with torch.no_grad():
        idx = agent.model.fsq.codes_to_indices(agent.model.encode(torch.as_tensor(batch.obs[:, 1])))  # the first target
    expected = np.mean([len(set(idx[:, j].tolist())) for j in range(2)]) / agent.cfg.num_codes
    assert metrics["codebook_usage"] == pytest.approx(expected)


def test_the_bf16_planner_ranks_like_the_fp32_one():
    """bf16 matmuls in every head a plan runs (dynamics, reward, critic, actor) move the expected codes by ~1e-2:
    the plans' values agree closely and the best candidates mostly coincide."""
    agent = _agent("small", seed=1)
    buf = _buffer(agent.cfg)
    rng = np.random.default_rng(0)
    for _ in range(3):
        agent.update(buf.sample(agent.cfg.batch_size, rng), log=False)
    planner = agent.planner
    obs = torch.as_tensor(rng.normal(size=(2, 39)), dtype=torch.float32)
    with torch.no_grad():
        feat = agent.model.features(agent.model.encode(obs)).repeat_interleave(256, 0)
        actions = torch.rand(512, agent.cfg.planner.mppi_horizon, 4, generator=torch.Generator().manual_seed(0)) * 2 - 1
        heads = torch.tensor([0, 1])
        exact = planner.value(feat, actions, heads, agent.model.planning_model("float32"))
        twin = agent.model.planning_model("bfloat16")
        low = planner.value(feat, actions, heads, twin)
    assert torch.corrcoef(torch.stack([exact, low]))[0, 1] > 0.999
    top_exact, top_low = set(exact.topk(32).indices.tolist()), set(low.topk(32).indices.tolist())
    assert len(top_exact & top_low) >= 24
    assert twin.dynamics[0].weight.dtype == twin.critic.out.weight.dtype == torch.bfloat16
    assert agent.model.planning_model("float32") is agent.model
    assert agent.model.planning_model("auto") is agent.model  # `small`: too small for bf16 to pay, fp32 everywhere
    paper_cfg = load_agent_config("paper")
    paper = WorldModel(39, 4, paper_cfg)
    assert paper.bf16_plans_faster() == bf16_is_fast(torch.device("cpu"))
    # bf16 is opt-in: by default even `paper` plans in fp32 (bf16 lost held goals on reach; benchmarks/README.md)
    assert paper.planning_model(paper_cfg.planner.plan_precision) is paper
    # the twin follows the model's weights (a plan after an update scores with the updated model), outside its state
    agent.update(buf.sample(agent.cfg.batch_size, rng), log=False)
    assert agent.model.planning_model("bfloat16") is twin
    torch.testing.assert_close(twin.reward[0].weight.float(), agent.model.reward[0].weight, atol=1e-2, rtol=1e-2)
    assert not any("twin" in k for k in agent.model.state_dict())


def test_plans_are_deterministic_for_a_seed():
    obs = np.random.default_rng(0).normal(size=(3, 39)).astype(np.float32)
    np.testing.assert_array_equal(_agent("tiny", seed=2).act(obs), _agent("tiny", seed=2).act(obs))


@pytest.mark.skipif(not torch.cuda.is_available(), reason="no CUDA device here")
def test_cuda_updates_and_plans_are_finite_and_deterministic():
    cfg = load_agent_config("tiny")
    batch = _buffer(cfg).sample(cfg.batch_size, np.random.default_rng(0))
    obs = np.random.default_rng(1).normal(size=(2, 39)).astype(np.float32)
    runs = []
    for _ in range(2):
        agent = DCWMAgent(39, 4, cfg, "cuda", seed=5)
        metrics = agent.update(batch)
        assert all(np.isfinite(v) for v in metrics.values())
        runs.append((metrics, agent.act(obs)))
    assert runs[0][0] == pytest.approx(runs[1][0], rel=1e-4)
    np.testing.assert_allclose(runs[0][1], runs[1][1], atol=1e-4)


@pytest.mark.parametrize("mode", ["mppi", "policy"])
def test_episodes_planned_together_are_the_episodes_planned_alone(mode):
    """`rollout_batch` plans all environments in one batch; each episode is still the one `rollout` gives alone
    (same seeds, same actions), including an environment that ends before the others."""
    from dcwm_pipeline.agent.policy import AgentPolicy
    from dcwm_pipeline.envs import load_env_config, make_env
    from dcwm_pipeline.rollout import rollout, rollout_batch

    protocol = load_env_config("mw", {"max_env_steps": 40})
    envs = [make_env("mw/reach-v3", protocol) for _ in range(3)]
    short = make_env("mw/reach-v3", load_env_config("mw", {"max_env_steps": 20}))
    try:
        agent = _agent("tiny", seed=3, mppi_action="sample")
        policy = AgentPolicy(agent, mode)
        seeds = [11, 12, 13]
        alone = [rollout(env, policy, s) for env, s in zip(envs, seeds)]
        together = rollout_batch(envs, policy, seeds)
        for a, b in zip(alone, together):
            np.testing.assert_allclose(a.actions, b.actions, atol=1e-5)
            np.testing.assert_allclose(a.observations, b.observations, atol=1e-4)
            assert a.info == b.info and a.length == b.length == 20
        mixed = rollout_batch([envs[0], short, envs[2]], policy, seeds)
        assert [ep.length for ep in mixed] == [20, 10, 20] and mixed[1].truncations[-1]
        np.testing.assert_allclose(mixed[2].actions, alone[2].actions, atol=1e-5)
    finally:
        for env in [*envs, short]:
            env.close()


_RSS_AFTER_FREE = """
import sys, torch
if sys.argv[1] == "keep":
    from dcwm_pipeline.runtime import keep_freed_memory
    assert keep_freed_memory()
def rss_mb():
    return int(open("/proc/self/statm").read().split()[1]) * 4096 / 2**20
x = torch.ones(256 * 2**20 // 4)  # 256 MB, touched
held = rss_mb()
del x
print(held - rss_mb())  # MB handed back to the OS at free
"""


@pytest.mark.skipif(not __import__("sys").platform.startswith("linux"), reason="glibc malloc settings (Linux)")
def test_freed_tensor_memory_is_kept_for_reuse_where_the_cli_asks():
    """torch has no CPU caching allocator: by default glibc unmaps a large tensor at free (its pages fault in again,
    zeroed, at the next); after `keep_freed_memory` the block stays in the heap for the next tensor."""
    import subprocess
    import sys

    def returned(mode: str) -> float:
        out = subprocess.run([sys.executable, "-c", _RSS_AFTER_FREE, mode], capture_output=True, text=True, check=True)
        return float(out.stdout.split()[-1])

    assert returned("default") > 200  # handed back
    assert returned("keep") < 10  # kept


def test_optimizers_are_fused_and_an_older_checkpoint_resumes_fused_with_its_own_state(tmp_path):
    """The kernels (fused Adam) are the code's choice; hyperparameters and moments come from the checkpoint, also
    from one written before the optimisers were fused."""
    import json

    from dcwm_pipeline.agent import load_checkpoint
    from dcwm_pipeline.agent.checkpoint import save_checkpoint

    agent = _agent("tiny")
    assert all(g["fused"] for o in (agent.wm_optim, agent.critic_optim, agent.actor_optim) for g in o.param_groups)
    buf = _buffer(agent.cfg)
    agent.update(buf.sample(agent.cfg.batch_size, np.random.default_rng(0)), log=False)
    rng_state = np.random.default_rng(0).bit_generator.state
    ckpt = save_checkpoint(tmp_path, 1, agent, "mw/reach-v3", [], extra={"numpy_rng": rng_state})
    state = json.loads((ckpt / "state.json").read_text())
    for meta in state["optimizers"].values():  # as an older run wrote it: no fused kernels
        for group in meta["param_groups"]:
            group["fused"] = None
    (ckpt / "state.json").write_text(json.dumps(state))
    loaded, _ = load_checkpoint(ckpt, device="cpu")
    assert all(g["fused"] for g in loaded.wm_optim.param_groups)
    moments = [s["exp_avg"] for s in agent.wm_optim.state.values()]
    for mine, theirs in zip(moments, [s["exp_avg"] for s in loaded.wm_optim.state.values()], strict=True):
        torch.testing.assert_close(mine, theirs, rtol=0, atol=0)
