"""Does continued training move a pretrained prior policy away from its competence? From a pretrained checkpoint,
`--updates` of fine-tuning's joint update (world model, critic, actor every `actor_update_freq`) on a fixed buffer
(the checkpoint's offline data, plus a fine-tuned run's online buffer with `--online`), no new env steps; then
the prior policy's success on the evaluation seeds, before and after, for each setting given to `--arm`.

    python benchmarks/prior_drift.py --checkpoint runs/sweep/weak/mw/pick-place-v3/0/pretrain \
        --online runs/sweep/weak/mw/pick-place-v3/0/finetune --arm actor_update_freq=2 --arm actor_update_freq=1

It isolates the update rule from the data the online phase brings: the same batches, in the same order, for every
arm (one numpy stream seeded 0). Episodes: the evaluation seeds (10,000,000 + k), acting with the prior policy.

`--eval-every N` evaluates the prior every N updates: is the loss of competence a drift or a fluctuation? An arm
with `prior_average=D` acts with the running average of the prior's weights; its live prior is evaluated beside it.

    python benchmarks/prior_drift.py --checkpoint runs/sweep/weak/mw/pick-place-v3/0/pretrain \
        --online runs/sweep/weak/mw/pick-place-v3/0/finetune --arm prior_average=0 --arm prior_average=0.998
        --eval-every 500
"""

from __future__ import annotations

import argparse
import dataclasses
import time

import numpy as np
import torch
import yaml

from dcwm_pipeline.agent import DCWMAgent, load_checkpoint
from dcwm_pipeline.agent.checkpoint import read_checkpoint_info
from dcwm_pipeline.agent.config import load_agent_config
from dcwm_pipeline.agent.policy import AgentPolicy
from dcwm_pipeline.config import to_dict
from dcwm_pipeline.data.replay import ReplayBuffer
from dcwm_pipeline.data.sources import load_datasets
from dcwm_pipeline.envs import make_env
from dcwm_pipeline.rollout import rollout
from dcwm_pipeline.settings import EVAL_SEED_BASE
from dcwm_pipeline.training.online import mixed_batch


def prior_success(agent: DCWMAgent, env, episodes: int, live: bool = False) -> str:
    """success_any / success_final (return) of the prior policy acting, or of its live weights when it averages them."""
    m = agent.model
    average, m.prior_avg = m.prior_avg, (None if live else m.prior_avg)
    try:
        eps = [rollout(env, AgentPolicy(agent, "policy"), EVAL_SEED_BASE + k) for k in range(episodes)]
    finally:
        m.prior_avg = average
    return (
        f"{np.mean([e.success_any for e in eps]):4.0%} / {np.mean([e.success_final for e in eps]):4.0%} "
        f"({np.mean([e.total_return for e in eps]):,.0f})"
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--checkpoint", required=True, help="a pretrained run or checkpoint folder")
    parser.add_argument("--online", help="a fine-tuned run whose online buffer joins the batches (offline_ratio 0.5)")
    parser.add_argument(
        "--arm",
        action="append",
        default=[],
        metavar="KEY=VALUE[,KEY=VALUE]",
        help="agent settings over the checkpoint's for one arm (repeatable; none: the checkpoint's own)",
    )
    parser.add_argument("--updates", type=int, default=3000, help="joint updates (3,000: one per env step of 3k steps)")
    parser.add_argument("--episodes", type=int, default=50)
    parser.add_argument(
        "--eval-every", type=int, default=0, help="also evaluate the prior every N updates (0: at the end only)"
    )
    args = parser.parse_args()

    info = read_checkpoint_info(args.checkpoint)
    base_cfg = load_agent_config(info.config.preset, to_dict(info.config))
    env = make_env(info.env_id)
    spec = env.spec

    def buffer() -> ReplayBuffer:
        return ReplayBuffer(spec.obs_dim, spec.act_dim, base_cfg.horizon, base_cfg.n_step, base_cfg.gamma)

    offline = buffer()
    for ep in load_datasets([d["path"] for d in info.datasets], expect_dims=(spec.obs_dim, spec.act_dim)).episodes:
        offline.add(ep)
    online = buffer()
    if args.online:
        online.load_state_arrays(read_checkpoint_info(args.online).replay_arrays())

    def pretrained(overrides: dict) -> DCWMAgent:
        cfg = dataclasses.replace(base_cfg, **overrides)
        agent = DCWMAgent(spec.obs_dim, spec.act_dim, cfg, torch.device("cpu"), seed=0)
        return load_checkpoint(info.path, agent=agent)[0]

    print(
        f"{info.env_id}: {offline.episodes} offline episodes, {online.episodes} online; {args.updates} updates; prior "
        f"policy over {args.episodes} episodes: success_any / success_final (return)"
    )
    print(f"  {'pretrained':<31} {prior_success(pretrained({}), env, args.episodes)}", flush=True)
    for arm in args.arm or [""]:
        overrides = {k: yaml.safe_load(v) for k, v in (kv.split("=", 1) for kv in arm.split(",") if kv)}
        agent, rng, start = pretrained(overrides), np.random.default_rng(0), time.perf_counter()
        for u in range(1, args.updates + 1):
            agent.update(mixed_batch(offline, online, base_cfg.batch_size, 0.5, rng), log=False)
            if u == args.updates or (args.eval_every and u % args.eval_every == 0):
                line = f"  {arm or 'checkpoint settings':<24} {u:>6} {prior_success(agent, env, args.episodes)}"
                if agent.model.prior_avg is not None:
                    line += f"   live weights: {prior_success(agent, env, args.episodes, live=True)}"
                print(f"{line}   [{time.perf_counter() - start:.0f} s]", flush=True)


if __name__ == "__main__":
    main()
