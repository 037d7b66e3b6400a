"""Model-free offline-to-online peers: what a user would pick instead of a world model, run as sweep arms.

Each peer is a well-kept library's algorithm with only the pieces of its published recipe the library lacks
written here (docs/guide/sweep.md, "Peers"). This module is light (no torch, no library import): the sweep checks a peer
arm's name and library here before any job runs."""

from __future__ import annotations

import importlib.util
import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from dcwm_pipeline.errors import DcwmError

PEER_FILE = "peer.json"  # in a peer's run folder: what it is, its settings and its sizes (read by `dcwm evaluate`)
WEIGHTS_FILE = "policy.safetensors"


@dataclass(frozen=True)
class Peer:
    """A peer method: the library it runs on (its import name), the command that installs it, and the module of
    dcwm_pipeline.peers that trains it (its `finetune`) and rebuilds its policy (its `load_policy`)."""

    name: str
    library: str  # import name, checked before any job runs
    install: str  # what the one-line error tells a user to run
    summary: str
    module: str  # dcwm_pipeline.peers.<module>, imported only when the peer runs


SB3_INSTALL = "pip install -c constraints.txt -e '.[peers]'"
# d3rlpy 2.8.1 pins gymnasium==1.0.0 while dcwm runs 1.4 (metaworld needs it): installed without its own
# requirements, which the `peers` extra brings instead (docs/guide/sweep.md, "Peers"; scripts/setup.sh does both).
D3RLPY_INSTALL = f"{SB3_INSTALL} && pip install --no-deps gym==0.26.2 d3rlpy==2.8.1"
PEERS: dict[str, Peer] = {
    "rlpd": Peer(
        "rlpd",
        "stable_baselines3",
        SB3_INSTALL,
        "SAC in RLPD's recipe (Ball et al., ICML 2023) on Stable-Baselines3",
        "rlpd",
    ),
    "iql": Peer(
        "iql",
        "d3rlpy",
        D3RLPY_INSTALL,
        "IQL (Kostrikov et al., ICLR 2022) on d3rlpy: offline pretraining, then online",
        "d3rlpy_peers",
    ),
    "calql": Peer(
        "calql",
        "d3rlpy",
        D3RLPY_INSTALL,
        "Cal-QL (Nakamoto et al., NeurIPS 2023) on d3rlpy: offline pretraining, then online",
        "d3rlpy_peers",
    ),
}


def known_peers() -> str:
    return ", ".join(PEERS)


def peer(name: str) -> Peer:
    """The registered peer of that name; an unknown one is a one-line error listing the known ones."""
    if name not in PEERS:
        raise DcwmError(f"unknown peer {name!r}; known peers: {known_peers()}")
    return PEERS[name]


def check_installed(name: str) -> None:
    """A peer whose library is not installed is one line naming the install command."""
    p = peer(name)
    if importlib.util.find_spec(p.library) is None:
        raise DcwmError(f"peer {name} needs {p.library.replace('_', '-')}, which is not installed: {p.install}")


def is_peer_run(path: str | Path) -> bool:
    """Whether a folder is a peer's run (it holds peer.json), not a dcwm checkpoint."""
    return (Path(path) / PEER_FILE).is_file()


def read_peer_run(path: str | Path) -> dict[str, Any]:
    """A peer run's peer.json, checked enough to act with it."""
    file = Path(path) / PEER_FILE
    try:
        info = json.loads(file.read_text())
    except (OSError, ValueError) as exc:
        raise DcwmError(f"{file} is not a readable peer run record ({exc.__class__.__name__})") from None
    missing = [k for k in ("peer", "env_id", "obs_dim", "act_dim", "settings") if k not in info]
    if missing or info.get("peer") not in PEERS:
        raise DcwmError(f"{file} is not a peer run record (missing {', '.join(missing) or 'a known peer'})")
    return info
