"""What the agent predicted beside what happened: one real episode and the model's per-step picture in one MCAP file.

A decoder-free world model has nothing to look at; this is what there is instead. During the episode the
planner returns its plan's record (`Planner.plan(…, record=True)`); after it, one batched pass over the real
observations and actions gives the codes of the real next observations and every prediction against them. The file is a
one-episode dcwm MCAP dataset (so `dcwm datasets inspect/validate` and Foxglove/Rerun open it) with these topics on the
same timeline (log time = simulated time, step t at t/control_freq):

    /model/plan       dcwm.PlanStep        at t: chosen and prior actions, the elites' mean and spread, their returns,
                                           the trust region's box (MPPI only)
    /model/value      dcwm.ValueStep       at t: Q(s_t, a_t), the planner's best J, the real discounted return-to-go
    /model/reward     dcwm.RewardStep      at t+1 (with /reward): predicted and real reward of step t
    /model/dynamics   dcwm.DynamicsStep    at t+1: next-code accuracy of obs t+1 one step and H steps ahead,
                                           surprise (cross-entropy of its real code), codebook usage so far

`read_model_log(path)` reads it back in one call: `log["reward.predicted"]`, `log["reward.real"]`, … per step.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from google.protobuf import descriptor_pb2, descriptor_pool, message_factory

from dcwm_pipeline.agent.planners import PlanRecord
from dcwm_pipeline.data.episode import DatasetMetadata, Episode
from dcwm_pipeline.errors import DcwmError, short

_F = descriptor_pb2.FieldDescriptorProto
_FLOATS, _FLOAT = (_F.TYPE_FLOAT, _F.LABEL_REPEATED), (_F.TYPE_FLOAT, _F.LABEL_OPTIONAL)
_IDS = [("episode", _F.TYPE_UINT32, _F.LABEL_OPTIONAL), ("step", _F.TYPE_UINT32, _F.LABEL_OPTIONAL)]
# topic → (message, its fields after episode/step, log time offset in steps: 0 at the decision, 1 at the outcome)
TOPICS: dict[str, tuple[str, list[str], list[tuple[int, int]], int]] = {
    "/model/plan": (
        "PlanStep",
        ["chosen", "prior", "elite_mean", "elite_std", "elite_returns", "trust_low", "trust_high"],
        [_FLOATS] * 7,
        0,
    ),
    "/model/value": ("ValueStep", ["q_chosen", "planner_return", "return_to_go"], [_FLOAT] * 3, 0),
    "/model/reward": ("RewardStep", ["predicted", "real", "error"], [_FLOAT] * 3, 1),
    "/model/dynamics": (
        "DynamicsStep",
        ["next_code_acc", "horizon_code_acc", "surprise", "codebook_usage"],
        [_FLOAT] * 4,
        1,
    ),
}
PREFIX = {topic: topic.removeprefix("/model/") for topic in TOPICS}  # "/model/reward" → columns "reward.<field>"


def _schema() -> tuple[bytes, dict[str, Any]]:
    proto = descriptor_pb2.FileDescriptorProto(name="dcwm/model_log.proto", package="dcwm", syntax="proto3")
    for name, fields, kinds, _ in TOPICS.values():
        msg = proto.message_type.add(name=name)
        for number, (field_name, (ftype, label)) in enumerate(
            [(n, (t, lab)) for n, t, lab in _IDS] + list(zip(fields, kinds)), 1
        ):
            msg.field.add(name=field_name, number=number, type=ftype, label=label)
    pool = descriptor_pool.DescriptorPool()
    pool.Add(proto)
    classes = {
        name: message_factory.GetMessageClass(pool.FindMessageTypeByName(f"dcwm.{name}"))
        for name, *_ in TOPICS.values()
    }
    fds = descriptor_pb2.FileDescriptorSet()
    fds.file.append(proto)
    return fds.SerializeToString(), classes


class PlanRecorder:
    """Wraps an agent's policy so each step's PlanRecord is kept (the planner records only while this is in use)."""

    def __init__(self, policy: Any) -> None:
        self.policy = policy
        self.plans: list[PlanRecord] = []

    def reset(self, seed: int) -> None:
        self.plans = []
        self.policy.reset(seed)

    def act(self, observation: np.ndarray) -> np.ndarray:
        action, plan = self.policy.act_recorded(observation)
        if plan is not None:
            self.plans.append(plan)
        return action

    def describe(self) -> dict[str, Any]:
        return self.policy.describe()


@torch.no_grad()
def episode_predictions(
    agent: Any, episode: Episode, plans: list[PlanRecord] = (), task: int | str | None = None
) -> dict[str, np.ndarray]:
    """Per-step predictions for a real episode, in one batched pass: columns "<topic>.<field>", each [T] or [T, n]
    (`task`: the task a multi-task agent acted for)."""
    m, cfg = agent.model, agent.cfg
    index = agent.task_index(task)

    def rows(n: int) -> torch.Tensor | None:
        return None if index is None else torch.full((n,), index, dtype=torch.long, device=agent.device)

    from dcwm_pipeline.agent.model.world_model import code_hits, fast_log_softmax, fast_softmax

    t = lambda x: torch.as_tensor(np.asarray(x), dtype=torch.float32, device=agent.device)  # noqa: E731
    obs, act = t(episode.observations), t(episode.actions)
    T, H, scale = act.shape[0], agent.planner_config.mppi_horizon, cfg.reward_scale
    codes = m.encode(obs, rows(T + 1))
    idx, feat = m.fsq.codes_to_indices(codes), m.features(codes)  # the real codes of every observation
    logits = m.dynamics_logits(feat[:-1], act, rows(T))
    pred_reward = m.predict_reward(feat[:-1], act, m.expected_features(fast_softmax(logits)), rows(T)) / scale
    surprise = -fast_log_softmax(logits).gather(-1, idx[1:].unsqueeze(-1)).squeeze(-1).mean(-1)  # nats per position
    horizon_acc = torch.full((T,), float("nan"), device=agent.device)
    if T >= H:  # from obs s with the real actions s…s+H-1, as the planner rolls (expected codes), against obs s+H
        f = feat[: T - H + 1]
        for h in range(H):
            lg = m.dynamics_logits(f, act[h : T - H + 1 + h], rows(T - H + 1))
            f = m.expected_features(fast_softmax(lg))
        horizon_acc[H - 1 :] = code_hits(lg, idx[H:]).float().mean(-1)
    seen = torch.nn.functional.one_hot(idx[1:], cfg.num_codes).cumsum(0) > 0  # [T, d, C]
    rewards = np.asarray(episode.rewards, np.float64)
    to_go, g = np.empty(T), 0.0
    for k in range(T - 1, -1, -1):
        g = rewards[k] + cfg.gamma * g
        to_go[k] = g
    cols = {
        "value.q_chosen": m.q(feat[:-1], act, task=rows(T)).mean(0) / scale,
        "value.return_to_go": to_go,
        "reward.predicted": pred_reward,
        "reward.real": rewards,
        "reward.error": pred_reward.cpu().numpy() - rewards,
        "dynamics.next_code_acc": code_hits(logits, idx[1:]).float().mean(-1),
        "dynamics.horizon_code_acc": horizon_acc,
        "dynamics.surprise": surprise,
        "dynamics.codebook_usage": seen.sum(-1).float().mean(-1) / cfg.num_codes,
    }
    nan = np.full(T, np.nan)
    if plans:  # one record per step (E = 1)
        first = lambda name: np.stack([getattr(p, name)[0].cpu().numpy() for p in plans])  # noqa: E731
        returns = first("elite_returns") / scale
        cols.update(
            {
                "value.planner_return": returns[:, 0],
                "plan.chosen": first("chosen"),
                "plan.elite_mean": first("elite_mean"),
                "plan.elite_std": first("elite_std"),
                "plan.elite_returns": returns,
            }
        )
        for name in ("prior", "trust_low", "trust_high"):
            if getattr(plans[0], name) is not None:
                cols[f"plan.{name}"] = first(name)
    else:
        cols["value.planner_return"] = nan
    return {
        k: (v.cpu().numpy() if isinstance(v, torch.Tensor) else np.asarray(v)).astype(np.float32)
        for k, v in cols.items()
    }


def summarize_predictions(cols: dict[str, np.ndarray]) -> dict[str, float]:
    """One line's worth: mean surprise and accuracies, reward error, and whether predicted and real rewards move
    together."""
    pred, real = cols["reward.predicted"], cols["reward.real"]

    def corr(a: np.ndarray, b: np.ndarray) -> float:
        ok = np.isfinite(a) & np.isfinite(b)
        return (
            float(np.corrcoef(a[ok], b[ok])[0, 1])
            if ok.sum() > 1 and a[ok].std() > 0 and b[ok].std() > 0
            else float("nan")
        )

    dp, dr = np.diff(pred), np.diff(real)
    moving = np.abs(dr) > 1e-6
    out = {
        "steps": int(len(pred)),
        "surprise_mean": float(np.mean(cols["dynamics.surprise"])),
        "next_code_acc": float(np.mean(cols["dynamics.next_code_acc"])),
        "horizon_code_acc": float(np.nanmean(cols["dynamics.horizon_code_acc"]))
        if np.isfinite(cols["dynamics.horizon_code_acc"]).any()
        else float("nan"),
        "codebook_usage": float(cols["dynamics.codebook_usage"][-1]) if len(pred) else float("nan"),
        "reward_mae": float(np.mean(np.abs(pred - real))),
        "reward_corr": corr(pred, real),
        # of the steps where the real reward changes, the share where the prediction moves the other way
        "reward_opposite_moves": float(np.mean(np.sign(dp[moving]) != np.sign(dr[moving])))
        if moving.any()
        else float("nan"),
        "value_corr": corr(cols["value.q_chosen"], cols["value.return_to_go"]),
    }
    if "plan.elite_std" in cols:
        out["elite_std_mean"] = float(np.mean(cols["plan.elite_std"]))
        if "plan.prior" in cols:
            out["chosen_minus_prior"] = float(np.mean(np.abs(cols["plan.chosen"] - cols["plan.prior"])))
    return out


def write_model_log(
    path: Path,
    episode: Episode,
    cols: dict[str, np.ndarray],
    metadata: DatasetMetadata,
    info: dict[str, Any],
    overwrite: bool = False,
) -> Path:
    """The episode (state, action, reward, success, JPEG camera frames) and the predictions, as one MCAP file."""
    from dcwm_pipeline.data.mcap_io import MCAPWriter

    schema, classes = _schema()
    writer = MCAPWriter(path, metadata, overwrite=overwrite, image_format="jpeg")
    try:
        writer.write(episode)
        dt = int(round(1e9 / metadata.control_freq))
        for topic, (name, fields, _, offset) in TOPICS.items():
            present = [f for f in fields if f"{PREFIX[topic]}.{f}" in cols]
            if not present:
                continue
            channel = writer.add_topic(topic, f"dcwm.{name}", schema)
            for k in range(episode.length):
                values = {f: cols[f"{PREFIX[topic]}.{f}"][k] for f in present}
                msg = classes[name](
                    episode=0, step=k, **{f: (v.tolist() if v.ndim else float(v)) for f, v in values.items()}
                )
                writer.add_message(channel, (k + offset) * dt, msg.SerializeToString(), k)
        summary = summarize_predictions(cols)
        writer.add_metadata(
            "dcwm.model_log", {"info": json.dumps(info, sort_keys=True), "summary": json.dumps(summary)}
        )
    except BaseException:
        writer.close(complete=False)
        raise
    writer.close()
    return writer.path


def log_episode(
    path: Path,
    agent: Any,
    episode: Episode,
    plans: list[PlanRecord],
    spec: Any,
    camera: str,
    info: dict[str, Any],
    overwrite: bool = False,
) -> Path:
    """Predictions for an episode rolled out with one camera (a PlanRecorder's plans), written next to its video."""
    image_size = tuple(episode.images[camera].shape[1:3])
    md = DatasetMetadata.for_env(
        spec,
        cameras=(camera,),
        image_size=image_size,
        policy=dict(episode.info),
        seed=episode.info.get("seed"),
    )
    c, p = agent.cfg, agent.planner_config
    info = {
        **info,
        "seed": episode.info.get("seed"),
        "horizon": p.mppi_horizon,
        "gamma": c.gamma,
        "recipe": c.recipe,
        "mppi_trust_radius": p.mppi_trust_radius,
        "mppi_action": p.mppi_action,
        "reward_input": c.reward_input,
    }
    path.parent.mkdir(parents=True, exist_ok=True)
    task = spec.env_id if agent.tasks is not None else None
    return write_model_log(path, episode, episode_predictions(agent, episode, plans, task), md, info, overwrite)


@dataclass
class ModelLog:
    """A model log read back: the real episode, the per-step columns ("reward.predicted", "plan.chosen", …), its
    info."""

    episode: Episode
    columns: dict[str, np.ndarray]
    info: dict[str, Any]
    control_freq: float

    def __getitem__(self, key: str) -> np.ndarray:
        return self.columns[key]

    @property
    def time(self) -> np.ndarray:
        """Seconds of simulated time of each step's decision (the plan's and the value's log time)."""
        return np.arange(self.episode.length) / self.control_freq

    def summary(self) -> dict[str, float]:
        return summarize_predictions(self.columns)


def has_model_topics(path: Path) -> bool:
    from mcap.reader import make_reader

    try:
        with open(path, "rb") as fh:
            summary = make_reader(fh).get_summary()
    except Exception:
        return False
    return summary is not None and any(c.topic in TOPICS for c in summary.channels.values())


def read_model_log(path: str | Path) -> ModelLog:
    """Read a file `evaluate --log-model` wrote: one call, numpy columns indexed by step (NaN where nothing was
    logged)."""
    from mcap.reader import make_reader
    from mcap_protobuf.decoder import DecoderFactory

    from dcwm_pipeline.data.mcap_io import MCAPReader

    path = Path(path)
    with MCAPReader(path) as reader:
        if len(reader) != 1:
            raise DcwmError(f"{path} holds {len(reader)} episodes; a model log holds one")
        episode, control_freq = reader.episode(0), reader.metadata.control_freq
    T = episode.length
    rows: dict[str, dict[int, Any]] = {}
    info: dict[str, Any] = {}
    try:
        with open(path, "rb") as fh:
            mreader = make_reader(fh, decoder_factories=[DecoderFactory()])
            for meta in mreader.iter_metadata():
                if meta.name == "dcwm.model_log":
                    info = json.loads(meta.metadata.get("info", "{}"))
            for _schema_rec, channel, _message, msg in mreader.iter_decoded_messages(topics=list(TOPICS)):
                for f in TOPICS[channel.topic][1]:
                    rows.setdefault(f"{PREFIX[channel.topic]}.{f}", {})[int(msg.step)] = getattr(msg, f)
    except DcwmError:
        raise
    except Exception as exc:
        raise DcwmError(f"{path}: cannot read its model topics ({short(exc)})") from None
    if not rows:
        raise DcwmError(f"{path} has no /model/* topics (write one with `dcwm evaluate --log-model`)")
    columns: dict[str, np.ndarray] = {}
    for key, by_step in rows.items():
        values = [by_step.get(k) for k in range(T)]
        width = max((len(v) for v in values if v is not None and not isinstance(v, float)), default=None)
        if width == 0:
            continue  # a repeated field never filled (no prior policy, no trust region)
        if width is None:
            columns[key] = np.array([math.nan if v is None else v for v in values], np.float32)
        else:
            columns[key] = np.array(
                [list(v) if v is not None and len(v) == width else [math.nan] * width for v in values], np.float32
            )
    return ModelLog(episode=episode, columns=columns, info=info, control_freq=control_freq)
