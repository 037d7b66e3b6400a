"""Draw a model log (`dcwm evaluate --log-model`) with matplotlib: the topics of the Foxglove layout, headless.

python benchmarks/plot_model_log.py runs/reach-inspect/videos/episode_000_seed10000000.mcap --out inspect.png
"""

from __future__ import annotations

import argparse


def main() -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from dcwm_pipeline.agent.model_log import read_model_log

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("path")
    parser.add_argument("--out", required=True)
    parser.add_argument("--dim", type=int, default=0, help="action dimension of the plan panel")
    args = parser.parse_args()

    log = read_model_log(args.path)
    t, frames = log.time, log.episode.images
    t1 = t + 1 / log.control_freq  # outcomes are logged at the next step
    fig = plt.figure(figsize=(14, 8), constrained_layout=True)
    grid = fig.add_gridspec(3, 4)
    cam = next(iter(frames), None)
    for j, k in enumerate((0, len(t) // 2, len(t))):
        ax = fig.add_subplot(grid[j, 0])
        if cam:
            ax.imshow(frames[cam][k])
        ax.set_title(f"{cam} at step {k}", fontsize=9)
        ax.axis("off")

    def panel(pos, title, series, ylabel=""):
        ax = fig.add_subplot(pos)
        for x, y, label, *style in series:
            ax.plot(x, y, label=label, **(style[0] if style else {}))
        ax.set_title(title, fontsize=10)
        ax.set_xlabel("simulated time (s)", fontsize=8)
        ax.set_ylabel(ylabel, fontsize=8)
        ax.legend(fontsize=7)
        return ax

    panel(
        grid[0, 1:3],
        "reward: predicted vs real",
        [(t1, log["reward.predicted"], "predicted"), (t1, log["reward.real"], "real")],
    )
    panel(
        grid[0, 3],
        "value",
        [
            (t, log["value.q_chosen"], "Q(s, a)"),
            (t, log["value.planner_return"], "planner's best J"),
            (t, log["value.return_to_go"], "real return-to-go"),
        ],
    )
    panel(
        grid[1, 1],
        "next-code accuracy",
        [
            (t1, log["dynamics.next_code_acc"], "1 step"),
            (t1, log["dynamics.horizon_code_acc"], f"{log.info.get('horizon')} steps"),
            (t1, log["dynamics.codebook_usage"], "codebook usage"),
        ],
    )
    panel(grid[1, 2], "surprise", [(t1, log["dynamics.surprise"], "CE of the real next code")], "nats / position")
    if "plan.chosen" in log.columns:
        d = args.dim
        series = [
            (t, log["plan.chosen"][:, d], "chosen"),
            (t, log["plan.elite_mean"][:, d], "elite mean", {"alpha": 0.6}),
        ]
        if "plan.prior" in log.columns:
            series.append((t, log["plan.prior"][:, d], "prior policy"))
        ax = panel(grid[1, 3], f"plan, action dim {d}", series)
        if "plan.trust_low" in log.columns:
            ax.fill_between(t, log["plan.trust_low"][:, d], log["plan.trust_high"][:, d], alpha=0.2, label="trust box")
        ax.fill_between(
            t,
            log["plan.elite_mean"][:, d] - log["plan.elite_std"][:, d],
            log["plan.elite_mean"][:, d] + log["plan.elite_std"][:, d],
            alpha=0.15,
            color="gray",
        )
        returns = log["plan.elite_returns"]
        panel(
            grid[2, 1:4],
            "elite returns (J) per step: best, median, worst elite",
            [
                (t, returns[:, 0], "best"),
                (t, returns[:, returns.shape[1] // 2], "median"),
                (t, returns[:, -1], "worst"),
            ],
        )
    s = log.summary()
    fig.suptitle(
        f"{log.episode.info.get('checkpoint', '')} seed {log.info.get('seed')} ({log.info.get('recipe')}): surprise "
        f"{s['surprise_mean']:.2f}, next-code acc {s['next_code_acc']:.0%}, reward MAE {s['reward_mae']:.2f}, "
        f"corr(pred, real reward) {s['reward_corr']:+.2f}",
        fontsize=10,
    )
    fig.savefig(args.out, dpi=80)
    print(args.out)


if __name__ == "__main__":
    main()
