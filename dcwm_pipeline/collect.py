"""`dcwm collect`: roll out a policy for N seeded episodes and log them to one dataset per format."""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml

from dcwm_pipeline import claims
from dcwm_pipeline.config import to_dict
from dcwm_pipeline.data import FORMATS, DatasetMetadata, Episode, create_writer, parse_formats
from dcwm_pipeline.data.files import check_file_name
from dcwm_pipeline.envs import load_env_config, make_env, parse_env_id
from dcwm_pipeline.envs.base import EnvSpec
from dcwm_pipeline.errors import DcwmError
from dcwm_pipeline.policies import Policy, make_policy, with_noise
from dcwm_pipeline.rollout import rollout
from dcwm_pipeline.run_folder import already_exists
from dcwm_pipeline.settings import CollectConfig


@dataclass
class CollectResult:
    paths: list[Path]
    episodes: int
    steps: int
    successes: int
    seconds: float
    returns: list[float]

    @property
    def success_rate(self) -> float:
        return self.successes / self.episodes if self.episodes else 0.0


def _policy(config: CollectConfig, spec: EnvSpec, trained: Any = None) -> Policy:
    """The policy `config` names: random, scripted, or a trained agent (`agent:<run>`, read already: `trained`), with
    its noise."""
    if not config.policy.startswith("agent:"):
        if config.planner:
            raise DcwmError("--plan sets how a trained agent plans; it needs --policy agent:<run or checkpoint>")
        return make_policy(config.policy, spec, config.noise, config.epsilon, config.seed)
    from dcwm_pipeline.agent.policy import agent_policy

    agent = agent_policy(trained, spec, config.planner, given=config.policy[len("agent:") :])
    return with_noise(agent, spec, config.noise, config.epsilon, config.seed)


def collect(config: CollectConfig, on_episode: Callable[[int, Episode], None] | None = None) -> CollectResult:
    """Collect `config.episodes` episodes with seeds seed, seed+1, …; every finished episode is durable."""
    if config.name is not None:
        check_file_name(config.name, "--name")
    formats = parse_formats(",".join(config.formats))
    prefix, task = parse_env_id(config.task)
    trained = None
    if config.policy.startswith("agent:"):  # a fine-tuned agent acts in the protocol it was trained in, unless --env
        from dcwm_pipeline.agent.checkpoint import read_checkpoint_info

        trained = read_checkpoint_info(config.policy[len("agent:") :])  # read and checked once, passed down
    env_config = load_env_config(prefix, config.env, trained=trained.env if trained is not None else None)
    env = make_env(f"{prefix}/{task}", env_config)
    try:
        unknown = [c for c in config.cameras if c not in env.spec.cameras]
        if unknown:
            raise DcwmError(
                f"unknown camera {unknown[0]!r} for {env.spec.env_id}; choose from {', '.join(env.spec.cameras)}"
            )
        policy = _policy(config, env.spec, trained)
        spec = env.spec
        metadata = DatasetMetadata.for_env(
            spec,
            cameras=tuple(config.cameras),
            image_size=(config.image_size, config.image_size) if config.cameras else None,
            policy=policy.describe(),
            env_config=to_dict(env_config),
            seed=config.seed,
        )
        config_text = yaml.safe_dump({"collect": to_dict(config), "env": to_dict(env_config)}, sort_keys=False)
        out = Path(config.out)
        paths = [out / f"{config.stem(task)}{FORMATS[fmt].extension}" for fmt in formats]
        stem = out / config.stem(task)  # its files are claimed (claims.py): a second collect of them is refused
        exts = [FORMATS[f].extension.lstrip(".") for f in formats]
        files = f"{stem}.{exts[0]}" if len(exts) == 1 else f"{stem}.{{{','.join(exts)}}}"
        with claims.claim(claims.file_claim(stem), "collect", what=files):
            for p in paths:  # check every output before creating any, so a refusal writes nothing
                if p.exists() and not config.overwrite:
                    raise already_exists(p)
            writers = []
            finished = False
            try:
                for fmt, p in zip(formats, paths):
                    writers.append(create_writer(fmt, p, metadata, config_text, overwrite=config.overwrite))
                start = time.perf_counter()
                steps = successes = 0
                returns: list[float] = []
                for i in range(config.episodes):
                    episode = rollout(env, policy, config.seed + i, config.cameras, config.image_size)
                    for writer in writers:
                        writer.write(episode)
                    steps += episode.length
                    successes += episode.success_any
                    returns.append(episode.total_return)
                    if on_episode is not None:
                        on_episode(i, episode)
                finished = True
            finally:
                for writer in writers:  # a failed or interrupted collect keeps its episodes but is not complete
                    writer.close(complete=finished)
            return CollectResult(paths, config.episodes, steps, successes, time.perf_counter() - start, returns)
    finally:
        env.close()
