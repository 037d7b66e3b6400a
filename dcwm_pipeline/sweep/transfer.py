"""Job folders as bytes, for a cluster whose nodes share no storage.

Then a job's record also carries its folder and those of the jobs it started from (a finetune needs the
pretrained checkpoint and the datasets it names); Ray hands the record to the next job, which writes whatever
its node lacks before it starts, and to the driver, which writes everything into the sweep folder.
"""

from __future__ import annotations

import io
import os
import shutil
import tarfile
from pathlib import Path

from dcwm_pipeline.claims import is_claim_file

FILES_KEY = "files"  # in a shipped record: {job folder: its tar.gz}


def pack(dirs: list[Path]) -> dict[str, bytes]:
    """Each folder as a gzipped tar (symlinks such as checkpoints/last kept as links)."""
    out = {}
    for d in dirs:
        buf = io.BytesIO()
        with tarfile.open(fileobj=buf, mode="w:gz") as tar:
            # a claim is this host's
            tar.add(d, arcname=".", filter=lambda m: None if is_claim_file(Path(m.name)) else m)
        out[str(d)] = buf.getvalue()
    return out


def unpack(files: dict[str, bytes]) -> list[Path]:
    """Write each folder that is not done here yet, whole or not at all (built aside, then renamed); those written."""
    written = []
    for name, data in files.items():
        d = Path(name)
        if (d / "done").is_file():
            continue
        tmp = d.with_name(f".{d.name}.unpack-{os.getpid()}")
        shutil.rmtree(tmp, ignore_errors=True)
        tmp.mkdir(parents=True)
        with tarfile.open(fileobj=io.BytesIO(data), mode="r:gz") as tar:
            tar.extractall(tmp, filter="tar")  # nothing outside the folder, no device files
        if d.exists():
            shutil.rmtree(d)  # an unfinished attempt's leftovers
        os.replace(tmp, d)
        written.append(d)
    return written
