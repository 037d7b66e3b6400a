"""The online loop's speed on this CPU: ms per update, ms per MPPI plan, env steps/s of the two, and how close each
comes to the machine's plain matmul throughput on the same shapes, for the `small` and `paper` presets.

Each measurement runs in a fresh worker process: it counts the matmul FLOPs of one plan and one update with forward
hooks on every linear layer (an update's gradient-tracked layers also do their two backward matmuls), times them, and
times plain `torch.mm`/`torch.bmm` calls of exactly those shapes in the same process, so the "% of GEMM" columns are
ratios measured side by side. The planner is timed in float32 and with `plan_precision: auto` (bf16 matmuls where
the CPU has them and the model is large enough). env steps/s = action repeat 2 ÷ (update + plan): one update per
agent step, as `finetune`; with the tree's default `plan_precision`, and with `auto`. Also timed: a float32 plan of 4
environments at once, per environment (how `evaluate` plans on the CPU), and the "GEMM floor", the env steps/s the
loop would reach if its update and fp32 plan cost only their matmuls at the plain GEMM rate: no fp32 implementation of
the same FLOPs goes faster on this machine.

`--baseline REF` measures a git revision (a temporary worktree) in the same run, alternating with the working tree,
and prints the speed-ups. The reference implementation's numbers come from issue 15 (aidanscannell/dcmpc, torch 2.4.1,
2 threads, another run): they are printed for orientation, not measured here.

    python benchmarks/planning_speed.py [--presets small,paper] [--plans 10] [--updates 10] [--baseline REF]
        [--rounds 2] [--json benchmarks/results/loop_speed.json]
"""

from __future__ import annotations

import argparse
import inspect
import itertools
import json
import os
import resource
import statistics
import subprocess
import sys
import tempfile
import time
import warnings
from pathlib import Path

warnings.filterwarnings("ignore")

ROOT = Path(__file__).resolve().parent.parent
# aidanscannell/dcmpc unmodified, torch 2.4.1, 2 threads, same settings and parameter counts (issue 15's table).
REFERENCE_MS = {"paper": {"update": 2368.0, "plan": 1982.0}, "small": {"update": 319.0, "plan": 221.0}}


# ---- the worker: one preset, one code tree (the one on PYTHONPATH) -------------------------------------------------
def _record_shapes(agent, run) -> list[tuple[int, int, int, int, bool, bool]]:
    """(batch, M, K, N, input grad, weight grad) of every linear layer call while `run()` runs."""
    import numpy as np
    import torch

    try:
        from dcwm_pipeline.agent.model.layers import EnsembleLinear
    except ImportError:  # trees before the agent package
        import importlib

        EnsembleLinear = importlib.import_module("dcwm_pipeline.model.layers").EnsembleLinear

    shapes: list[tuple[int, int, int, int, bool, bool]] = []

    def hook(module, inputs, output):
        x, on = inputs[0], torch.is_grad_enabled()
        grads = (on and x.requires_grad, on and module.weight.requires_grad)
        if isinstance(module, torch.nn.Linear):
            shapes.append((1, int(np.prod(x.shape[:-1])), module.in_features, module.out_features, *grads))
        else:
            shapes.append((output.shape[0], x.shape[-2], module.weight.shape[1], module.weight.shape[2], *grads))

    handles = [
        m.register_forward_hook(hook) for m in agent.model.modules() if isinstance(m, torch.nn.Linear | EnsembleLinear)
    ]
    run()
    for h in handles:
        h.remove()
    return shapes


def _gemms(shapes) -> list[tuple[int, int, int, int]]:
    """The plain matmuls those calls amount to: forward, and the input's and the weight's gradient where tracked."""
    out = []
    for b, m, k, n, input_grad, weight_grad in shapes:
        out += [(b, m, k, n)] + [(b, m, n, k)] * input_grad + [(b, k, m, n)] * weight_grad
    return out


def _time_gemms(gemms, repeats: int) -> float:
    """Median seconds of one pass of torch.mm/bmm over `gemms` (inputs and outputs preallocated)."""
    import torch

    ops = [
        (torch.randn(b, m, k), torch.randn(b, k, n), torch.empty(b, m, n))
        if b > 1
        else (torch.randn(m, k), torch.randn(k, n), torch.empty(m, n))
        for b, m, k, n in gemms
    ]

    def one_pass():
        for a, w, o in ops:
            torch.bmm(a, w, out=o) if a.ndim == 3 else torch.mm(a, w, out=o)

    one_pass()
    return _median_s(one_pass, repeats)


def _median_s(fn, repeats: int) -> float:
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
    return statistics.median(times)


def worker(preset: str, plans: int, updates: int) -> dict:
    import numpy as np
    import torch

    from dcwm_pipeline.data.episode import Episode
    from dcwm_pipeline.data.replay import ReplayBuffer

    try:  # the agent package
        from dcwm_pipeline.agent import DCWMAgent, load_agent_config
        from dcwm_pipeline.agent.planners import planner_keys

        PLANNER_KEYS = planner_keys()
    except ImportError:  # trees before it: `dcwm_pipeline.agent` a module, the config in the `model` package
        import importlib

        from dcwm_pipeline.agent import DCWMAgent

        load_agent_config = importlib.import_module("dcwm_pipeline.model").load_agent_config
        PLANNER_KEYS = importlib.import_module("dcwm_pipeline.model.config").PLANNER_KEYS

    try:  # the process settings the tree's `dcwm` CLI applies (absent from older trees)
        from dcwm_pipeline.runtime import keep_freed_memory

        keep_freed_memory()
    except ImportError:
        pass
    rng = np.random.default_rng(0)
    cfg = load_agent_config(preset)
    agent = DCWMAgent(39, 4, cfg, "cpu", seed=0)
    obs = rng.normal(size=39).astype(np.float32)
    buf = ReplayBuffer(39, 4, cfg.horizon, cfg.n_step, cfg.gamma)
    for _ in range(20):
        trunc = np.zeros(100, bool)
        trunc[-1] = True
        buf.add(
            Episode(
                rng.normal(size=(101, 39)).astype(np.float32),
                rng.uniform(-1, 1, (100, 4)).astype(np.float32),
                rng.uniform(0, 10, 100).astype(np.float32),
                np.zeros(100, bool),
                trunc,
                np.zeros(100, bool),
            )
        )
    # The loop's updates between logged ones skip the metrics, where this tree can.
    quiet = {"log": False} if "log" in inspect.signature(agent.update).parameters else {}
    batches = itertools.cycle([buf.sample(cfg.batch_size, rng) for _ in range(4)])

    def update():
        agent.update(next(batches), **quiet)

    precisions = ["float32", "auto"] if "plan_precision" in PLANNER_KEYS else [None]
    if precisions[0]:
        agent.set_planner(plan_precision="float32")
    plan_shapes = _record_shapes(agent, lambda: (agent.reset(), agent.act(obs)))
    update_shapes = _record_shapes(agent, update)
    result = {
        "preset": preset,
        "params": sum(p.numel() for n, p in agent.model.named_parameters() if "target" not in n),
        "threads": torch.get_num_threads(),
        "torch": torch.__version__,
    }
    plan_gemms, update_gemms = _gemms(plan_shapes), _gemms(update_shapes)
    result["plan_gflop"] = sum(2 * b * m * k * n for b, m, k, n in plan_gemms) / 1e9
    result["update_gflop"] = sum(2 * b * m * k * n for b, m, k, n in update_gemms) / 1e9
    for precision in precisions:
        if precision:
            agent.set_planner(plan_precision=precision)
        agent.reset()
        agent.act(obs)
        result[f"plan_ms_{precision or 'float32'}"] = _median_s(lambda: agent.act(obs), plans) * 1e3
    result.setdefault("plan_ms_auto", result["plan_ms_float32"])
    if precisions[0]:  # evaluation's CPU default: 4 episodes in one plan (`rollout.batch_size_for`), fp32, per episode
        agent.set_planner(plan_precision="float32")
    four = rng.normal(size=(4, 39)).astype(np.float32)
    agent.reset()
    agent.act(four)
    result["plan_ms_per_env_of_4"] = _median_s(lambda: agent.act(four), max(3, plans // 2)) * 1e3 / 4
    default = getattr(cfg, "plan_precision", "float32")  # what the tree's agents plan with unless told otherwise
    result["plan_default"] = default if f"plan_ms_{default}" in result else "float32"
    update()
    result["update_ms"] = _median_s(update, updates) * 1e3
    result["plan_gemm_ms"] = _time_gemms(plan_gemms, max(5, plans)) * 1e3
    result["update_gemm_ms"] = _time_gemms(update_gemms, max(5, updates)) * 1e3
    result["peak_rss_mb"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024  # Linux: KiB
    return result


# ---- the driver ------------------------------------------------------------------------------------------------
def run_worker(tree: Path, preset: str, args) -> dict:
    env = {**os.environ, "PYTHONPATH": str(tree)}
    cmd = [sys.executable, __file__, "--worker", preset, "--plans", str(args.plans), "--updates", str(args.updates)]
    out = subprocess.run(cmd, env=env, cwd=tree, capture_output=True, text=True, check=True).stdout
    return json.loads(out.strip().splitlines()[-1])


def summarise(runs: list[dict]) -> dict:
    """Medians over rounds of every timing; the rest from the first run."""
    keys = [k for k in runs[0] if k.endswith("_ms")]
    merged = {**runs[0], **{k: statistics.median(r[k] for r in runs) for k in keys}}
    merged["plan_pct_gemm"] = 100 * merged["plan_gemm_ms"] / merged["plan_ms_float32"]
    merged["update_pct_gemm"] = 100 * merged["update_gemm_ms"] / merged["update_ms"]
    merged["env_steps_per_s"] = 2000 / (merged["update_ms"] + merged[f"plan_ms_{merged.get('plan_default', 'auto')}"])
    merged["env_steps_per_s_float32"] = 2000 / (merged["update_ms"] + merged["plan_ms_float32"])
    merged["env_steps_per_s_auto"] = 2000 / (merged["update_ms"] + merged["plan_ms_auto"])
    # The most any fp32 implementation of these FLOPs reaches here: plan and update at the plain GEMM rate, nothing
    # else.
    merged["env_steps_per_s_gemm_floor"] = 2000 / (merged["update_gemm_ms"] + merged["plan_gemm_ms"])
    ref = REFERENCE_MS.get(merged["preset"])
    if ref:
        ref_rate = 2000 / (ref["update"] + ref["plan"])
        merged["vs_reference_issue15"] = merged["env_steps_per_s"] / ref_rate
        merged["gemm_floor_vs_reference_issue15"] = merged["env_steps_per_s_gemm_floor"] / ref_rate
    return merged


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--presets", default="small,paper")
    parser.add_argument("--plans", type=int, default=10)
    parser.add_argument("--updates", type=int, default=10)
    parser.add_argument(
        "--rounds", type=int, default=1, help="Alternate the trees this many times; medians are reported."
    )
    parser.add_argument(
        "--baseline", default=None, help="A git revision to measure beside the working tree (e.g. HEAD~3)."
    )
    parser.add_argument("--json", type=Path, default=None)
    parser.add_argument("--worker", default=None, help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.worker:
        print(json.dumps(worker(args.worker, args.plans, args.updates)))
        return

    trees = {"working tree": ROOT}
    tmp = None
    if args.baseline:
        tmp = Path(tempfile.mkdtemp(prefix="dcwm-baseline-"))
        subprocess.run(
            ["git", "-C", str(ROOT), "worktree", "add", "--detach", str(tmp), args.baseline],
            check=True,
            capture_output=True,
        )
        trees = {f"baseline {args.baseline}": tmp, **trees}
    runs: dict[tuple[str, str], list[dict]] = {}
    try:
        for r in range(args.rounds):
            for preset in args.presets.split(","):
                for name, tree in trees.items():
                    runs.setdefault((name, preset), []).append(run_worker(tree, preset, args))
                    print(f"round {r + 1}: {name}, {preset} done", file=sys.stderr)
    finally:
        if tmp is not None:
            subprocess.run(["git", "-C", str(ROOT), "worktree", "remove", "--force", str(tmp)], capture_output=True)
    rows = {key: summarise(v) for key, v in runs.items()}
    first = next(iter(rows.values()))
    print(
        f"torch {first['torch']}, {first['threads']} thread(s), MetaWorld sizes (obs 39, action 4), medians of "
        f"{args.rounds} round(s)"
    )
    head = (
        f"{'tree':<22}{'preset':<7}{'params':>7}{'ms/update':>10}{'upd %GEMM':>10}{'ms/plan fp32':>13}"
        f"{'plan %GEMM':>11}{'ms/plan auto':>13}{'per env of 4':>13}{'env steps/s':>12}{'(auto)':>7}{'vs ref*':>8}"
        f"{'floor':>7}{'(vs ref)':>9}"
        f"{'peak RSS':>10}"
    )
    print(head)
    for (name, preset), m in rows.items():
        print(
            f"{name:<22}{preset:<7}{m['params'] / 1e6:>6.2f}M{m['update_ms']:>10.1f}{m['update_pct_gemm']:>9.0f}%"
            f"{m['plan_ms_float32']:>13.1f}{m['plan_pct_gemm']:>10.0f}%{m['plan_ms_auto']:>13.1f}"
            f"{m.get('plan_ms_per_env_of_4', float('nan')):>13.1f}{m['env_steps_per_s']:>12.2f}"
            f"{m.get('env_steps_per_s_auto', float('nan')):>7.2f}{m.get('vs_reference_issue15', float('nan')):>7.1f}×"
            f"{m['env_steps_per_s_gemm_floor']:>7.2f}{m.get('gemm_floor_vs_reference_issue15', float('nan')):>8.1f}×"
            f"{m.get('peak_rss_mb', float('nan')):>7.0f} MB"
        )
    if args.baseline:
        base_name = next(iter(trees))
        for preset in args.presets.split(","):
            b, w = rows[(base_name, preset)], rows[("working tree", preset)]
            print(
                f"speed-up at {preset}, working tree ÷ {args.baseline}: update {b['update_ms'] / w['update_ms']:.2f}×, "
                f"plan fp32 {b['plan_ms_float32'] / w['plan_ms_float32']:.2f}×, plan "
                f"{b['plan_ms_auto'] / w['plan_ms_auto']:.2f}×, "
                f"env steps/s {w['env_steps_per_s'] / b['env_steps_per_s']:.2f}×"
            )
    print(
        "% GEMM: plain torch.mm/bmm time of the same matmul shapes ÷ the measured time (100 % = the step costs only "
        "its "
        "matmuls at this machine's fp32 rate). ms/plan auto: plan_precision auto (bf16 where it pays). env steps/s: "
        "with "
        "the tree's default plan_precision (auto at stop 13, float32 since); (auto): with auto. *vs ref: env steps/s ÷ "
        "the "
        "reference implementation's, from issue 15's numbers (2 threads, another run), not measured here. per env of "
        "4: "
        "ms of a float32 plan of 4 environments at once, per environment (evaluation's CPU default). floor: env "
        "steps/s "
        "if the update and the fp32 plan cost only their matmuls at the plain GEMM rate, the most any fp32 "
        "implementation "
        "of these FLOPs reaches on this machine; (vs ref): that ÷ the reference's."
    )
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps({f"{n} | {p}": m for (n, p), m in rows.items()}, indent=2))


if __name__ == "__main__":
    main()
