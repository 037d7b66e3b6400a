"""Can a learned model rank actions? The question MPPI puts to it, measured against the simulator.

At states along scripted-expert episodes (seeds 10_000…, never in the data), perturb the expert's action
K times (uniform ±--spread per dimension), step the real environment for each (by replaying the episode's
action prefix from its seed: deep-copying a MetaWorld env does not copy its simulation faithfully), and report,
averaged over states, the correlation across the K actions between the true one-step reward and

- `reward`: the reward head on the predicted step (what MPPI sums),
- `value_pred`: V(ĉ') = Q(ĉ', π(ĉ')) at the predicted expected next code (MPPI's terminal term),
- `value_true`: the same at the encoding of the true next observation (the critic alone, no dynamics error),
- `q_direct`: Q(c, a), the critic given the action itself,

plus next-code accuracy under the perturbed actions. Positive and near 1 is what planning needs.

    python benchmarks/model_ranking.py --checkpoint runs/bench/pretrain_learning/reach-v3/run --task mw/reach-v3
"""

from __future__ import annotations

import argparse
import warnings

import numpy as np

warnings.filterwarnings("ignore")


def main() -> None:
    import torch

    from dcwm_pipeline.agent import load_agent
    from dcwm_pipeline.envs import make_env
    from dcwm_pipeline.policies import make_policy

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--checkpoint", required=True)
    parser.add_argument("--task", default="mw/reach-v3")
    parser.add_argument("--episodes", type=int, default=3)
    parser.add_argument("--steps", type=int, default=30, help="states per episode (from its start)")
    parser.add_argument("--actions", type=int, default=32, help="perturbed actions per state")
    parser.add_argument("--spread", type=float, default=0.5)
    args = parser.parse_args()

    agent = load_agent(args.checkpoint, device="cpu")
    m = agent.model
    env, probe = make_env(args.task, terminate_on_success=False), make_env(args.task, terminate_on_success=False)
    expert = make_policy("scripted", env.spec)
    rng = np.random.default_rng(0)

    def t(x: np.ndarray) -> torch.Tensor:
        return torch.as_tensor(np.asarray(x, np.float32))

    corr: dict[str, list[tuple[int, float]]] = {k: [] for k in ("reward", "value_pred", "value_true", "q_direct")}
    acc: list[float] = []
    for seed in range(10_000, 10_000 + args.episodes):
        obs, prefix = env.reset(seed), []
        expert.reset(seed)
        for i in range(args.steps):
            a_expert = expert.act(obs)
            acts = np.clip(a_expert + rng.uniform(-args.spread, args.spread, (args.actions, env.spec.act_dim)), -1, 1)
            nxt, rew = [], []
            for a in acts:
                probe.reset(seed)
                for b in prefix:
                    probe.step(b)
                s = probe.step(a)
                nxt.append(s.observation)
                rew.append(s.reward)
            with torch.no_grad():
                f0 = m.features(m.encode(t(obs[None]))).expand(len(acts), -1)
                a_t, next_codes = t(acts), m.encode(t(np.array(nxt)))
                f_true, f_pred = m.features(next_codes), m.next_features(f0, a_t)
                scores = {
                    "reward": m.predict_reward(f0, a_t, f_pred),
                    "value_pred": m.q(f_pred, m.pi(f_pred)).mean(0),
                    "value_true": m.q(f_true, m.pi(f_true)).mean(0),
                    "q_direct": m.q(f0, a_t).mean(0),
                }
                hits = m.dynamics_logits(f0, a_t).argmax(-1) == m.fsq.codes_to_indices(next_codes)
            acc.append(float(hits.float().mean()))
            if np.std(rew) > 1e-6:
                for k, v in scores.items():
                    corr[k].append((i, float(np.corrcoef(v.numpy(), rew)[0, 1])))
            step = env.step(a_expert)
            prefix.append(a_expert)
            obs = step.observation
    print(f"{args.task}, {args.checkpoint}: {len(acc)} states x {args.actions} actions (expert ± {args.spread})")
    print(f"next-code accuracy under perturbed actions: {np.mean(acc):.3f}")
    for k, v in corr.items():
        print(
            f"corr(true reward, {k:<10}) = {np.nanmean([c for _, c in v]):+.2f}   (first 10 states of each episode: "
            f"{np.nanmean([c for i, c in v if i < 10]):+.2f})"
        )


if __name__ == "__main__":
    main()
