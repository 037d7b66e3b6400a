#!/usr/bin/env bash
# Does a change leave behaviour as it was? The quickstart's pipeline, shortened (8 + 8 episodes of mw/reach-v3,
# 200 + 300 pretraining updates, 300 online env steps, 4 evaluation episodes), run at two commits on this machine
# with one thread each, then every number compared: the collected episodes, pretrain's and finetune's metrics.csv,
# and evaluate's eval_info.json. On one machine training is deterministic, so any difference is a change of
# behaviour (or of the order of arithmetic, which the diff shows as a first differing row).
#   bash scripts/same_numbers.sh OLD_COMMIT [NEW_COMMIT]      (NEW default: the working tree)
set -euo pipefail
ROOT=$(cd "$(dirname "$0")/.." && pwd)
OLD=${1:?usage: same_numbers.sh OLD_COMMIT [NEW_COMMIT]}
NEW=${2:-}
WORK=$(mktemp -d /tmp/dcwm-same.XXXX)
trap 'git -C "$ROOT" worktree remove --force "$WORK/old" >/dev/null 2>&1 || true; [ -n "$NEW" ] && git -C "$ROOT" worktree remove --force "$WORK/new" >/dev/null 2>&1 || true' EXIT
git -C "$ROOT" worktree add --detach "$WORK/old" "$OLD" >/dev/null 2>&1
if [ -n "$NEW" ]; then git -C "$ROOT" worktree add --detach "$WORK/new" "$NEW" >/dev/null 2>&1; SRC_NEW=$WORK/new; else SRC_NEW=$ROOT; fi
PY=$ROOT/.venv/bin/python
pipeline() {  # $1 source tree (shadows the editable install), $2 output folder
  local src=$1 out=$2
  # the installed package maps dcwm_pipeline.cli to the checkout's cli/: a tree that shadows it needs the same
  [ "$src" = "$ROOT" ] || [ -e "$src/dcwm_pipeline/cli" ] || ln -s ../cli "$src/dcwm_pipeline/cli"
  ( cd "$src" && export PYTHONPATH=$src OMP_NUM_THREADS=1 MKL_NUM_THREADS=1
    D="$PY -m dcwm_pipeline.cli.app"
    $D collect --task mw/reach-v3 --episodes 8 --out "$out/data" --overwrite
    $D collect --task mw/reach-v3 --episodes 8 --seed 1000 --noise 0.3 --out "$out/data" --overwrite
    $D pretrain --dataset "$out/data/reach-v3_scripted.hdf5" --dataset "$out/data/reach-v3_scripted-n0.3.hdf5" \
      --steps 200 --prior-steps 300 --out "$out/pretrain" --overwrite
    $D finetune --checkpoint "$out/pretrain" --steps 300 --eval-every 300 --eval-episodes 2 --out "$out/finetune" --overwrite
    $D evaluate --checkpoint "$out/finetune" --episodes 4 --out "$out/evaluate" --overwrite ) > "$out.log" 2>&1 \
    || { echo "error: the pipeline failed at $src (log: $out.log)"; tail -5 "$out.log"; exit 1; }
}
pipeline "$WORK/old" "$WORK/run-old" & A=$!
pipeline "$SRC_NEW" "$WORK/run-new" & B=$!
wait $A; wait $B
"$PY" - "$WORK/run-old" "$WORK/run-new" <<'PY'
import csv, json, sys
from pathlib import Path
import numpy as np
from dcwm_pipeline.data import open_dataset
old, new = map(Path, sys.argv[1:])
same = True
def report(name, ok, detail=""):
    global same
    same &= ok
    print(f"{'same     ' if ok else 'DIFFERENT'} {name}{'  ' + detail if detail else ''}")
for f in sorted((old / "data").glob("*.hdf5")):
    with open_dataset(f) as a, open_dataset(new / "data" / f.name) as b:
        ok = len(a) == len(b) and all(
            np.array_equal(getattr(a.episode(i), k), getattr(b.episode(i), k))
            for i in range(len(a)) for k in ("observations", "actions", "rewards"))
    report(f"data/{f.name}", ok)
VOLATILE = {"time", "seconds", "wall_s", "sps", "updates_per_s", "env_steps_per_s", "fps", "elapsed"}
for stage in ("pretrain", "finetune"):
    ra, rb = (list(csv.DictReader(open(p / stage / "metrics.csv"))) for p in (old, new))
    keys = [k for k in ra[0] if k in rb[0] and not any(v in k for v in VOLATILE) and not k.endswith("_s")] if ra and rb else []
    diff = next((i for i, (x, y) in enumerate(zip(ra, rb)) if any(x[k] != y[k] for k in keys)), None)
    report(f"{stage}/metrics.csv ({len(ra)} rows, {len(keys)} columns)", len(ra) == len(rb) and diff is None,
           "" if diff is None else f"first differing row {diff}: " + ", ".join(
               f"{k} {ra[diff][k]} vs {rb[diff][k]}" for k in keys if ra[diff][k] != rb[diff][k])[:300])
ea, eb = (json.load(open(p / "evaluate" / "eval_info.json")) for p in (old, new))
agg = lambda e: {k: v for k, v in e.get("aggregate", e).items() if isinstance(v, (int, float, list))}
ok = agg(ea) == agg(eb) and ea["per_episode"] == eb["per_episode"]
report("evaluate/eval_info.json (aggregate, per episode)", ok, "" if ok else f"{agg(ea)} vs {agg(eb)}")
sys.exit(0 if same else 1)
PY
