"""Offline-to-online on many MetaWorld tasks with the defaults a user gets (no flags).

Per task and seed, a chain of stages, each skipped when its output is already complete (a killed run
resumes where it stopped):

    collect   50 scripted + 50 noisy-scripted (σ = 0.3) episodes                  <out>/<task>/<seed>/data/
    pretrain  `dcwm pretrain` defaults (recipe offline-to-online, preset small)    <out>/<task>/<seed>/pretrain/
    offline   the scripted expert, the prior policy and MPPI, 10 episodes each     <out>/<task>/<seed>/offline.json
    finetune  `dcwm finetune --checkpoint` defaults for --online-steps env steps   <out>/<task>/<seed>/finetune/
    done      the evaluations of the fine-tuned run, read from its metrics.csv     <results>/<task>_seed<seed>.json

Evaluation seeds (10,000,000 + 1000·seed + k) are never data seeds. Jobs run in --workers processes at one
torch thread each. `--summarize` (also run at the end) prints one table, the mean over tasks with a 95 %
bootstrap CI, writes summary.csv / summary.json and a plot (fine-tuned success beside the published from-scratch
DCWM / TD-MPC2 success at 100k env steps) into --results, which is kept in the repository.

    python benchmarks/offline_to_online.py --tasks drawer-close-v3,button-press-v3,push-v3,hammer-v3,sweep-into-v3,\\
        pick-place-v3,coffee-pull-v3,assembly-v3 --seeds 0 --online-steps 10000 --workers 2 --out runs/bench/o2o
    python benchmarks/offline_to_online.py --summarize
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import time
import traceback
from concurrent.futures import ProcessPoolExecutor, as_completed
from pathlib import Path
from typing import Any

DATA_SEED_STRIDE = 100_000  # job seed s collects from seeds s·100000 + [0, 50) and + [1000, 1050)


def run_job(task: str, seed: int, out: str, results: str, online_steps: int, eval_every: int, eval_episodes: int,
            pretrain_steps: int | None = None, finetune_set: dict[str, Any] | None = None) -> dict[str, Any]:
    """All stages of one (task, seed), in this process; returns its result (also written to result.json)."""
    import warnings

    warnings.filterwarnings("ignore")
    import torch

    torch.set_num_threads(1)

    from dcwm_pipeline.agent.checkpoint import load_agent, read_checkpoint_info
    from dcwm_pipeline.agent.policy import AgentPolicy
    from dcwm_pipeline.collect import CollectConfig, collect
    from dcwm_pipeline.config import to_dict
    from dcwm_pipeline.envs import make_env
    from dcwm_pipeline.evaluation.metrics import aggregate
    from dcwm_pipeline.policies import make_policy
    from dcwm_pipeline.rollout import rollout
    from dcwm_pipeline.training.offline import pretrain, pretrain_config
    from dcwm_pipeline.training.online import EVAL_SEED_BASE, finetune, finetune_config

    job = Path(out) / task / str(seed)
    result_path = Path(results) / f"{task}_seed{seed}.json"
    if result_path.exists():
        return json.loads(result_path.read_text())
    t0 = time.perf_counter()
    timings: dict[str, float] = {}
    env_id = f"mw/{task}"

    data = job / "data"
    sources = {"scripted": (0, 0.0), "scripted-n0.3": (1000, 0.3)}
    paths = []
    for label, (offset, noise) in sources.items():
        path = data / f"{task}_{label}.hdf5"
        if not path.exists():  # the writer renames into place only when whole
            collect(CollectConfig(task=env_id, policy="scripted", episodes=50, seed=seed * DATA_SEED_STRIDE + offset, noise=noise,
                                  out=str(data), overwrite=True))
        paths.append(str(path))
    timings["collect_s"] = time.perf_counter() - t0

    t = time.perf_counter()
    run = job / "pretrain"
    if not (run / "checkpoints" / "last").exists() or not (run / "done").exists():
        pretrain(pretrain_config(datasets=tuple(paths), out=str(run), seed=seed, overwrite=True,
                                 **({"steps": pretrain_steps} if pretrain_steps else {})))
        (run / "done").write_text("")
    timings["pretrain_s"] = time.perf_counter() - t

    t = time.perf_counter()
    offline_path = job / "offline.json"
    if not offline_path.exists():
        env = make_env(env_id)
        seeds = [EVAL_SEED_BASE + seed * 1000 + k for k in range(eval_episodes)]
        agent = load_agent(run, "cpu")
        policies = {"scripted": make_policy("scripted", env.spec, seed=seed), "offline_policy": AgentPolicy(agent, "policy"),
                    "offline_mppi": AgentPolicy(agent, "mppi")}
        offline = {}
        for name, policy in policies.items():
            eps = [rollout(env, policy, s) for s in seeds]
            offline[name] = aggregate([{"success_any": e.success_any, "success_final": e.success_final, "return": e.total_return}
                                       for e in eps])
        env.close()
        offline_path.write_text(json.dumps(offline, indent=2))
    offline = json.loads(offline_path.read_text())
    timings["offline_eval_s"] = time.perf_counter() - t

    t = time.perf_counter()
    ft = job / "finetune"
    evals: list[dict[str, Any]] = []
    agent_cfg = read_checkpoint_info(run).config
    recipe = agent_cfg.recipe
    if online_steps > 0:  # 0: the offline stages only
        resume = (ft / "checkpoints" / "last").exists()
        finished = resume and read_checkpoint_info(ft).extra.get("env_steps", 0) >= online_steps
        cfg = finetune_config(checkpoint=str(run), steps=online_steps, eval_every=eval_every, eval_episodes=eval_episodes,
                              checkpoint_every=eval_every, out=str(ft), seed=seed, resume=resume, overwrite=not resume,
                              overrides=dict(finetune_set or {}))
        if not finished:  # killed after its last checkpoint, before its result was written
            finetune(cfg)
        with open(ft / "metrics.csv", newline="") as fh:
            evals = [{"env_step": int(float(r["env_step"])), "success_any": float(r["eval_success_any"]),
                      "success_final": float(r["eval_success_final"]), "return": float(r["eval_return"])}
                     for r in csv.DictReader(fh) if r.get("eval_success_any")]
        recipe, agent_cfg = cfg.recipe, read_checkpoint_info(ft).config
    timings["finetune_s"] = time.perf_counter() - t
    result = {"task": task, "seed": seed, "online_steps": online_steps, "eval_episodes": eval_episodes,
              "recipe": recipe, "finetune_set": dict(finetune_set or {}), "offline": offline, "finetune": evals, "timings": timings,
              "pretrain_steps": _pretrain_steps(run), "seconds": time.perf_counter() - t0,
              "agent": to_dict(agent_cfg)}
    result_path.parent.mkdir(parents=True, exist_ok=True)
    result_path.write_text(json.dumps(result, indent=2))
    return result


def _pretrain_steps(run: Path) -> int:
    import yaml

    return int(yaml.safe_load((run / "config.yaml").read_text())["pretrain"]["steps"])


def summarize(out: Path) -> None:
    """One table over every <task>_seed<seed>.json in `out`: per task (mean over seeds) and the mean over tasks."""
    import numpy as np

    from dcwm_pipeline.evaluation.metrics import bootstrap_ci

    results = [json.loads(p.read_text()) for p in sorted(out.glob("*_seed*.json"))]
    if not results:
        raise SystemExit(f"no <task>_seed<seed>.json results in {out}")
    by_task: dict[str, list[dict[str, Any]]] = {}
    for r in results:
        by_task.setdefault(r["task"], []).append(r)
    cols = ["scripted", "offline_policy", "offline_mppi"]
    steps = sorted({e["env_step"] for r in results for e in r["finetune"]})
    rows = []
    for task, rs in sorted(by_task.items()):
        row: dict[str, Any] = {"task": task, "seeds": len(rs)}
        for c in cols:
            for m in ("success_any", "success_final"):
                row[f"{c}_{m}"] = float(np.mean([r["offline"][c][m] for r in rs]))
        for s in steps:
            for m in ("success_any", "success_final"):
                vals = [e[m] for r in rs for e in r["finetune"] if e["env_step"] == s]
                row[f"ft{s}_{m}"] = float(np.mean(vals)) if vals else float("nan")
        row["minutes"] = float(np.mean([r["seconds"] for r in rs])) / 60
        rows.append(row)
    keys = [k for k in rows[0] if k not in ("task", "seeds")]
    mean = {"task": "mean", "seeds": sum(r["seeds"] for r in rows)}
    ci = {}
    for k in keys:
        vals = np.array([r[k] for r in rows], dtype=float)
        vals = vals[np.isfinite(vals)]
        mean[k] = float(vals.mean()) if len(vals) else float("nan")
        ci[k] = bootstrap_ci(vals) if len(vals) else (float("nan"), float("nan"))
    with open(out / "summary.csv", "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows([*rows, mean])
    (out / "summary.json").write_text(json.dumps({"rows": rows, "mean": mean, "ci95": ci}, indent=2))

    def cell(r: dict[str, Any], c: str) -> str:
        return f"{r[c + '_success_any']:.0%} / {r[c + '_success_final']:.0%}"

    heads = ["scripted", "offline policy", "offline MPPI", *[f"fine-tuned {s / 1000:g}k" for s in steps]]
    names = [*cols, *[f"ft{s}" for s in steps]]
    print("success_any / success_final, mean over seeds; fine-tuned = MPPI after N online env steps")
    print("| task | seeds | " + " | ".join(heads) + " | minutes |")
    print("|---" * (len(heads) + 3) + "|")
    for r in [*rows, mean]:
        print(f"| {r['task']} | {r['seeds']} | " + " | ".join(cell(r, c) for c in names) + f" | {r['minutes']:.0f} |")
    last = f"ft{steps[-1]}" if steps else "offline_mppi"
    lo, hi = ci[f"{last}_success_any"]
    ratio = mean[f"{last}_success_final"] / max(mean["scripted_success_final"], 1e-9)
    print(f"\nmean over {len(rows)} tasks at the last evaluation: success_any {mean[f'{last}_success_any']:.0%} "
          f"(95% CI {lo:.0%}–{hi:.0%}), success_final {mean[f'{last}_success_final']:.0%} "
          f"= {ratio:.0%} of the scripted expert's {mean['scripted_success_final']:.0%}")
    _plot(results, out / "offline_to_online.png")


def _plot(results: list[dict[str, Any]], path: Path) -> None:
    """Mean fine-tuned success over tasks against env steps, beside the published from-scratch curves."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    from dcwm_pipeline.evaluation.plots import reference_curves

    tasks = sorted({r["task"] for r in results})
    steps = sorted({e["env_step"] for r in results for e in r["finetune"]})
    fig, ax = plt.subplots(figsize=(6, 4))
    for metric, style in (("success_any", "-o"), ("success_final", "--o")):
        xs = [0, *steps]
        ys = [np.mean([r["offline"]["offline_mppi"][metric] for r in results]),
              *[np.mean([e[metric] for r in results for e in r["finetune"] if e["env_step"] == s]) for s in steps]]
        ax.plot(xs, np.array(ys) * 100, style, label=f"dcwm offline→online ({metric})")
    expert = 100 * np.mean([r["offline"]["scripted"]["success_any"] for r in results])
    ax.axhline(expert, color="gray", ls="-.", label="scripted expert (success_any)")
    for method, color in (("DCWM", "tab:green"), ("TD-MPC2", "tab:red")):  # published, from scratch, first point ≥ 100k
        at = [reference_curves(t).get(method, []) for t in tasks]
        vals = [next(v for step, v in curve if step >= 100_000) for curve in at if curve]
        if vals:
            ax.axhline(100 * float(np.mean(vals)), color=color, ls=":", label=f"published {method} from scratch at 100k env steps")
    ax.set_xlabel("online env steps")
    ax.set_ylabel(f"mean success over {len(tasks)} tasks (%)")
    ax.set_ylim(-2, 102)
    ax.legend(fontsize=7, loc="lower center", bbox_to_anchor=(0.5, -0.45), ncol=2)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    print(f"plot: {path}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--tasks", default="drawer-close-v3,button-press-v3,push-v3,hammer-v3,sweep-into-v3,pick-place-v3,"
                        "coffee-pull-v3,assembly-v3")
    parser.add_argument("--seeds", default="0")
    parser.add_argument("--online-steps", type=int, default=10_000, help="0: the offline stages only")
    parser.add_argument("--eval-every", type=int, default=5_000)
    parser.add_argument("--eval-episodes", type=int, default=10)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--out", default="runs/bench/offline_to_online", help="run folders (data, checkpoints)")
    parser.add_argument("--results", default=str(Path(__file__).parent / "results" / "offline_to_online"),
                        help="one JSON per finished job, the summary and the plot")
    parser.add_argument("--summarize", action="store_true", help="only print the table of the finished jobs in --results")
    parser.add_argument("--pretrain-steps", type=int, default=None, help="[default: pretrain's own, by data size] (smoke checks)")
    parser.add_argument("--finetune-set", action="append", default=[], metavar="KEY=VALUE",
                        help="an agent setting for the online stage only (e.g. to fine-tune existing checkpoints otherwise)")
    args = parser.parse_args()
    out = Path(args.out)
    results = Path(args.results)
    if args.summarize:
        summarize(results)
        return
    from dcwm_pipeline.config import parse_overrides

    os.environ["OMP_NUM_THREADS"] = "1"  # inherited by the workers: two torch processes on 2 cores must not spin
    jobs = [(t.strip(), int(s)) for s in args.seeds.split(",") for t in args.tasks.split(",") if t.strip()]
    failed = []
    with ProcessPoolExecutor(args.workers) as pool:
        futures = {pool.submit(run_job, t, s, str(out), str(results), args.online_steps, args.eval_every, args.eval_episodes,
                               args.pretrain_steps, parse_overrides(args.finetune_set)): (t, s)
                   for t, s in jobs}
        for fut in as_completed(futures):
            t, s = futures[fut]
            try:
                r = fut.result()
                last = r["finetune"][-1] if r["finetune"] else {}
                print(f"done {t} seed {s}: offline policy {r['offline']['offline_policy']['success_any']:.0%}, "
                      f"offline MPPI {r['offline']['offline_mppi']['success_any']:.0%}, fine-tuned "
                      + (f"{last['success_any']:.0%} / {last['success_final']:.0%}" if last else "(not run)")
                      + f" in {r['seconds'] / 60:.0f} min", flush=True)
            except Exception:  # one failed job does not stop the others; its traceback is kept
                failed.append((t, s))
                (out / t / str(s)).mkdir(parents=True, exist_ok=True)
                (out / t / str(s) / "error.txt").write_text(traceback.format_exc())
                print(f"FAILED {t} seed {s}: see {out / t / str(s) / 'error.txt'}", flush=True)
    summarize(results)
    if failed:
        raise SystemExit(f"{len(failed)} job(s) failed: {failed}")


if __name__ == "__main__":
    main()
