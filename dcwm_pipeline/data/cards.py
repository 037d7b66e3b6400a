"""Dataset cards: the README.md a dataset carries on the Hub, generated from its metadata and contents.

A card answers what someone deciding whether to use the data asks first (which task, which protocol,
which policy and noise, how many episodes and steps, how often it succeeds, what the columns are) and
shows how to load it with dcwm and with lerobot. The YAML header is what the Hub indexes: license,
the `LeRobot` tag and a `configs` entry that points its dataset viewer at the parquet files.
"""

from __future__ import annotations

import json

from dcwm_pipeline.data.episode import DatasetMetadata
from dcwm_pipeline.data.lerobot_io import CODEBASE_VERSION, lerobot_features
from dcwm_pipeline.data.summary import DatasetSummary

LICENSE = "apache-2.0"

_FEATURE_MEANING = {
    "observation.state": "state s_t (the extra last frame holds the final state s_T)",
    "action": "action a_t in [-1, 1] (zero on the final frame)",
    "next.reward": "reward after a_t",
    "next.done": "episode ended after a_t (terminated or truncated)",
    "next.truncated": "ended by the time limit after a_t",
    "next.success": "task solved after a_t",
    "final_observation": "True only on the extra last frame that keeps s_T",
}


def dataset_card(summary: DatasetSummary, repo_id: str, extra_files: list[str] = (), license: str = LICENSE) -> str:
    """README.md text for a dataset: YAML front matter for the Hub, then a human-readable card."""
    md = summary.metadata
    policy = md.get("policy", {})
    tags = ["LeRobot", "dcwm", "robotics", md.get("suite", ""), md.get("task", "")]
    header = [
        "---",
        f"license: {license}",
        "task_categories:",
        "- robotics",
        "tags:",
        *[f"- {t}" for t in dict.fromkeys(tags) if t],
        "configs:",
        "- config_name: default",
        "  data_files: data/*/*.parquet",
        "---",
    ]
    env_config = md.get("env_config") or {}
    protocol = (
        f"action repeat {md['action_repeat']}, {md['control_freq']:g} Hz control, at most {md['max_episode_steps']} "
        "agent steps per episode"
    )
    if env_config:
        protocol += "; " + ", ".join(f"`{k}={v}`" for k, v in sorted(env_config.items()))
    noise = ", ".join(f"{k}={v}" for k, v in policy.items() if k != "policy") or "none"
    success = (
        (
            f"{summary.success_any:.1%} of episodes succeed at some step (`success_any`), {summary.success_final:.1%} "
            "at the last step (`success_final`)"
        )
        if md.get("has_success", True)
        else "n/a"
    )
    features = lerobot_features(DatasetMetadata.from_json(json.dumps(md)))
    schema = ["| column | dtype | shape | meaning |", "|---|---|---|---|"]
    for key, ft in features.items():
        meaning = _FEATURE_MEANING.get(key, f"camera `{key.rsplit('.', 1)[-1]}` at t, PNG (lossless)")
        schema.append(f"| `{key}` | {ft['dtype']} | {list(ft['shape'])} | {meaning} |")
    files = "\n".join(f"- `{f}`" for f in extra_files)
    also = f"\nAlso in this repository (the same episodes in dcwm's other formats):\n\n{files}\n" if files else ""
    # fmt: off
    body = f"""
# {repo_id}

Trajectories of **{md['env_id']}** collected with dcwm (Discrete Codebook World Models),
stored as a LeRobot {CODEBASE_VERSION} dataset (tag `{CODEBASE_VERSION}` marks the format version).

| | |
|---|---|
| task | `{md['task']}` ({md['suite']}) |
| environment protocol | {protocol} |
| policy | `{policy.get('policy', '?')}` (noise: {noise}) |
| episodes | {summary.episodes} |
| steps | {summary.steps} (episode length {summary.length_min}–{summary.length_max}) |
| success rate | {success} |
| return | {summary.return_mean:.2f} ± {summary.return_std:.2f} |
| seeds | episode i uses seed {md.get('seed')} + i |
| dcwm version | {md['dcwm_version']} (schema {md['schema_version']}) |
| license | {license} |

## Schema

One row per frame, {md['control_freq']:g} frames per second. An episode of T steps is T+1 frames: the
extra last frame keeps the final observation, as dcwm's HDF5 and MCAP files do. Drop the rows where
`final_observation` is True for LeRobot's usual one-row-per-action view.

{chr(10).join(schema)}

`meta/dcwm.json` holds dcwm's dataset metadata, the resolved collection config and each episode's seed,
policy and noise, so every episode can be regenerated.
{also}
## Load it

With dcwm:

```bash
dcwm datasets pull {repo_id} --out {repo_id.split('/')[-1]}     # or use hf://{repo_id} wherever a dataset path goes
dcwm datasets inspect hf://{repo_id}
```

```python
from dcwm_pipeline.data import open_dataset

with open_dataset("hf://{repo_id}") as ds:
    episode = ds.episode(0)  # observations [T+1, {md['obs_dim']}], actions [T, {md['act_dim']}],
                             # rewards, success, images
```

With lerobot:

```python
from lerobot.datasets.lerobot_dataset import LeRobotDataset

ds = LeRobotDataset("{repo_id}", revision="{CODEBASE_VERSION}")
frame = ds[0]    # dict of tensors: observation.state, action, next.reward, …
```
"""
    # fmt: on

    return "\n".join(header) + "\n" + body
