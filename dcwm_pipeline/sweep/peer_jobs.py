"""A peer arm's finetune job: its peer trained from the upstream collect job's files (dcwm_pipeline.peers), with
the sweep's finetune options (the same online budget, seed, evaluations), recorded as a dcwm finetune job is so the
report reads both alike (jobs.py adds the evaluations its metrics.csv logged, as for every finetune job). Its
evaluate job is the plain one: `dcwm evaluate` reads a peer run."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

from dcwm_pipeline.sweep.spec import Job


def finetune_peer(
    job: Job, job_dir: Path, options: dict[str, Any], upstream: dict[str, Any] | None, tick: Callable[..., None]
) -> dict[str, Any]:
    from dcwm_pipeline.config import build
    from dcwm_pipeline.peers import check_installed
    from dcwm_pipeline.peers.run import finetune_peer as run_peer
    from dcwm_pipeline.settings import FinetuneConfig

    name = options["peer"]
    check_installed(name)
    assert upstream is not None and upstream["stage"] == "collect"  # spec.check_options refuses a peer without collect
    opts = {k: v for k, v in options.items() if k != "peer"}
    datasets = [*opts.pop("datasets", ()), *upstream["result"]["datasets"]]
    cfg = build(FinetuneConfig, {**opts, "task": job.task, "out": str(job_dir), "seed": job.seed, "overwrite": True})
    res = run_peer(name, cfg, datasets, on_episode=tick)  # a killed attempt starts over (overwrite)
    # from_scratch: no pretrained agent, so the report draws no starting arm for it
    return {
        "run_dir": str(Path(res["run_dir"]).resolve()),
        "env_steps": res["env_steps"],
        "episodes": res["episodes"],
        "from_scratch": True,
        "resumed": False,
        "act": name,
        "peer": name,
        "updates_per_step": cfg.updates_per_step,
    }
