"""Planning and update speed of the `small` and `paper` presets on this CPU, and how close the planner gets
to the machine's matmul throughput.

For each preset: ms per MPPI action (one environment), updates/s (batch of the preset's size), the
planner's matmul FLOPs per action (counted with forward hooks on every linear layer), its achieved
GFLOP/s, and the GFLOP/s of plain `torch.mm` calls with exactly the same shapes in the same order,
measured in the same run. Also the plan time with torch.softmax in place of dcwm's short-axis softmax.

    python benchmarks/planning_speed.py [--presets small,paper] [--plans 20] [--updates 10]
"""

from __future__ import annotations

import argparse
import statistics
import time
import warnings

import numpy as np
import torch

warnings.filterwarnings("ignore")


def record_matmul_shapes(agent, obs) -> list[tuple[int, int, int, int]]:
    """(batch, M, K, N) of every linear layer call in one plan."""
    from dcwm_pipeline.model.layers import EnsembleLinear

    shapes: list[tuple[int, int, int, int]] = []

    def hook(module, inputs, output):
        x = inputs[0]
        if isinstance(module, torch.nn.Linear):
            shapes.append((1, int(np.prod(x.shape[:-1])), module.in_features, module.out_features))
        else:
            shapes.append((output.shape[0], x.shape[-2], module.weight.shape[1], module.weight.shape[2]))

    handles = [m.register_forward_hook(hook) for m in agent.model.modules() if isinstance(m, torch.nn.Linear | EnsembleLinear)]
    agent.reset()
    agent.act(obs)
    for h in handles:
        h.remove()
    return shapes


def time_plain_matmuls(shapes, repeats: int) -> float:
    """Seconds for one pass of torch.mm/bmm over the recorded shapes (inputs preallocated)."""
    operands = [(torch.randn(b, m, k), torch.randn(b, k, n)) if b > 1 else (torch.randn(m, k), torch.randn(k, n))
                for b, m, k, n in shapes]
    outs = [torch.empty(a.shape[:-1] + (w.shape[-1],)) for a, w in operands]

    def one_pass():
        for (a, w), o in zip(operands, outs):
            torch.bmm(a, w, out=o) if a.ndim == 3 else torch.mm(a, w, out=o)

    one_pass()
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        one_pass()
        times.append(time.perf_counter() - t)
    return statistics.median(times)


def time_plans(agent, obs, plans: int) -> float:
    agent.reset()
    agent.act(obs)
    times = []
    for _ in range(plans):
        t = time.perf_counter()
        agent.act(obs)
        times.append(time.perf_counter() - t)
    return statistics.median(times)


def main() -> None:
    from dcwm_pipeline.agent import DCWMAgent
    from dcwm_pipeline.data.episode import Episode
    from dcwm_pipeline.data.replay import ReplayBuffer
    from dcwm_pipeline.model import load_agent_config, world_model

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--presets", default="small,paper")
    parser.add_argument("--plans", type=int, default=20)
    parser.add_argument("--updates", type=int, default=10)
    args = parser.parse_args()
    print(f"torch {torch.__version__}, {torch.get_num_threads()} threads, MetaWorld sizes (obs 39, action 4)")
    rng = np.random.default_rng(0)
    header = f"{'preset':<8}{'params':>9}{'ms/action':>11}{'torch-softmax ms':>18}{'GFLOP/plan':>12}{'GFLOP/s':>9}{'mm GFLOP/s':>12}{'ratio':>7}{'updates/s':>11}"
    rows = []
    for preset in args.presets.split(","):
        cfg = load_agent_config(preset)
        agent = DCWMAgent(39, 4, cfg, "cpu", seed=0)
        obs = rng.normal(size=39).astype(np.float32)
        shapes = record_matmul_shapes(agent, obs)
        flops = sum(2 * b * m * k * n for b, m, k, n in shapes)
        plan_s = time_plans(agent, obs, args.plans)
        original = world_model.fast_softmax
        world_model.fast_softmax = lambda x: torch.softmax(x, -1)
        torch_softmax_s = time_plans(agent, obs, max(3, args.plans // 4))
        world_model.fast_softmax = original
        mm_s = time_plain_matmuls(shapes, max(5, args.plans))
        buf = ReplayBuffer(39, 4, cfg.horizon, cfg.n_step, cfg.gamma)
        for _ in range(20):
            trunc = np.zeros(100, bool)
            trunc[-1] = True
            buf.add(Episode(rng.normal(size=(101, 39)).astype(np.float32), rng.uniform(-1, 1, (100, 4)).astype(np.float32),
                            rng.uniform(0, 10, 100).astype(np.float32), np.zeros(100, bool), trunc, np.zeros(100, bool)))
        agent.update(buf.sample(cfg.batch_size, rng))
        t = time.perf_counter()
        for _ in range(args.updates):
            agent.update(buf.sample(cfg.batch_size, rng))
        ups = args.updates / (time.perf_counter() - t)
        params = sum(p.numel() for n, p in agent.model.named_parameters() if "target" not in n)
        rows.append(f"{preset:<8}{params / 1e6:>8.2f}M{plan_s * 1e3:>11.1f}{torch_softmax_s * 1e3:>18.1f}{flops / 1e9:>12.2f}"
                    f"{flops / plan_s / 1e9:>9.1f}{flops / mm_s / 1e9:>12.1f}{mm_s / plan_s:>7.2f}{ups:>11.2f}")
    print(header)
    print("\n".join(rows))
    print("ratio = planner GFLOP/s ÷ plain matmul GFLOP/s of the same shapes (1.0 = the planner costs only its matmuls)")


if __name__ == "__main__":
    main()
