"""The one episode loop: a policy in an environment into a canonical Episode (collect, evaluate and the online loop).

`on_step(t, observation, action, step)` runs after each env step of a single-environment rollout, before the
policy acts again: the online loop's agent updates go there.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator, Sequence

import numpy as np

from dcwm_pipeline.data.episode import Episode
from dcwm_pipeline.envs.base import Env, StepResult
from dcwm_pipeline.policies.base import Policy

OnStep = Callable[[int, np.ndarray, np.ndarray, StepResult], None]  # (t, observation acted on, action, step result)


def rollout(
    env: Env,
    policy: Policy,
    seed: int,
    cameras: Sequence[str] = (),
    image_size: int = 128,
    on_step: OnStep | None = None,
) -> Episode:
    """One seeded episode; arrays are preallocated so the loop costs little beyond env and policy. `on_step(t,
    observation, action, step)` after each env step (and its frames), before the next act."""
    return rollout_batch([env], policy, [seed], cameras, image_size, on_step)[0]


def batchable(policy: Policy) -> bool:
    """Whether a policy acts on many observations at once (`reset_batch`; a trained agent's batched plan)."""
    return hasattr(policy, "reset_batch")


def rollout_batch(
    envs: Sequence[Env],
    policy: Policy,
    seeds: Sequence[int],
    cameras: Sequence[str] = (),
    image_size: int = 128,
    on_step: OnStep | None = None,
) -> list[Episode]:
    """Seeded episodes of several environments in lockstep, the policy acting on all their observations at once
    (one batched plan a step instead of one per environment). A policy with `reset_batch` gives each episode its own
    random stream, so each is the episode `rollout` gives alone; an environment that ends early waits, its rows
    ignored. One environment: the plain per-episode loop, for any policy, with `on_step` (see `rollout`)."""
    E, spec = len(envs), envs[0].spec
    if E > 1 and not batchable(policy):
        raise ValueError(f"{policy.name} does not act on a batch; roll its episodes out one at a time")
    if E > 1 and on_step is not None:
        raise ValueError("on_step runs after each step of one environment; roll the episodes out one at a time")
    T = spec.episode_length
    obs = np.empty((E, T + 1, spec.obs_dim), dtype=np.float32)
    actions = np.empty((E, T, spec.act_dim), dtype=np.float32)
    rewards = np.empty((E, T), dtype=np.float32)
    terminations, truncations, success = np.zeros((E, T), bool), np.zeros((E, T), bool), np.zeros((E, T), bool)
    frames = [{cam: np.empty((T + 1, image_size, image_size, 3), dtype=np.uint8) for cam in cameras} for _ in envs]
    policy.reset_batch(list(seeds)) if E > 1 else policy.reset(seeds[0])  # type: ignore[attr-defined]
    for e, env in enumerate(envs):
        obs[e, 0] = env.reset(seeds[e])
        for cam in cameras:
            frames[e][cam][0] = env.render(cam, image_size)
    length = np.full(E, T)  # steps each episode took
    done = np.zeros(E, bool)
    for t in range(T):
        act = policy.act(obs[:, t]) if E > 1 else policy.act(obs[0, t])[None]
        for e in np.flatnonzero(~done):
            env = envs[e]
            actions[e, t] = act[e]
            step = env.step(act[e])
            obs[e, t + 1] = step.observation
            rewards[e, t], terminations[e, t], truncations[e, t], success[e, t] = (
                step.reward,
                step.terminated,
                step.truncated,
                step.success,
            )
            for cam in cameras:
                frames[e][cam][t + 1] = env.render(cam, image_size)
            if on_step is not None:
                on_step(t, obs[e, t], actions[e, t], step)
            if step.terminated or step.truncated:
                done[e], length[e] = True, t + 1
        if done.all():
            break
        obs[done, t + 1] = obs[done, length[done]]  # a finished episode's observation stays put while the others run
    episodes = []
    for e in range(E):
        n = int(length[e])
        if not (terminations[e, n - 1] or truncations[e, n - 1]):  # env length shorter than the spec said: mark the cut
            truncations[e, n - 1] = True
        episodes.append(
            Episode(
                observations=obs[e, : n + 1].copy(),
                actions=actions[e, :n].copy(),
                rewards=rewards[e, :n].copy(),
                terminations=terminations[e, :n].copy(),
                truncations=truncations[e, :n].copy(),
                success=success[e, :n].copy(),
                images={c: f[: n + 1] for c, f in frames[e].items()},
                info={"seed": int(seeds[e]), **policy.describe()},
            )
        )
    return episodes


def batch_size_for(device: object) -> int:
    """Environments to plan together by default: 10 on a GPU, where a plan's cost is mostly fixed; 4 on the CPU, where a
    `small` plan is bound by its many small ops and a batch shares them (the quickstart's checkpoint, 12 episodes:
    57.5 → 38.7 s on 2 threads, 79.2 → 75.6 s on one; 10 at once was slower than 4). `paper`'s plans, bound by their
    matmuls, neither gain nor lose (benchmarks/README.md)."""
    return 10 if str(device).startswith("cuda") else 4


def rollout_seeds(
    pool: list[Env],
    make_env: Callable[[], Env],
    policy: Policy,
    seeds: Sequence[int],
    batch: int,
    cameras: Sequence[str] = (),
    image_size: int = 128,
) -> Iterator[Episode]:
    """The episodes of `seeds`, in order, `batch` at a time where the policy plans a batch. `pool` holds the
    environments (at least one), grown with `make_env()` when a batch needs more; the caller closes them."""
    k = max(1, min(batch, len(seeds))) if batchable(policy) else 1
    while len(pool) < k:
        pool.append(make_env())
    for i in range(0, len(seeds), k):
        chunk = list(seeds[i : i + k])
        yield from rollout_batch(pool[: len(chunk)], policy, chunk, cameras, image_size)
