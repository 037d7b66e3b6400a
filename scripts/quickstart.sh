#!/usr/bin/env bash
# The main job on a small built-in default, end to end on one MetaWorld task (≈ 10 minutes on 2 CPU cores
# after setup): collect scripted + noisy-scripted data → pretrain the `small` agent offline → fine-tune it
# online with MPPI → evaluate with videos, metrics and plots.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
DCWM=.venv/bin/dcwm
TASK=${TASK:-mw/reach-v3}
NAME=${TASK#mw/}
OUT=${OUT:-runs/quickstart}
$DCWM doctor
$DCWM collect --task "$TASK" --policy scripted --episodes 20 --seed 0 --format hdf5,mcap --out "$OUT/data" --overwrite
$DCWM collect --task "$TASK" --policy scripted --episodes 20 --seed 1000 --noise 0.3 --format hdf5 --out "$OUT/data" --overwrite
$DCWM datasets validate "$OUT/data/${NAME}_scripted.mcap"
$DCWM pretrain --dataset "$OUT/data/${NAME}_scripted.hdf5" --dataset "$OUT/data/${NAME}_scripted-n0.3.hdf5" \
  --preset small --steps 1000 --out "$OUT/pretrain" --overwrite
$DCWM finetune --checkpoint "$OUT/pretrain" --task "$TASK" --steps 2000 --eval-every 1000 --eval-episodes 3 \
  --out "$OUT/finetune" --overwrite
$DCWM evaluate --checkpoint "$OUT/finetune" --task "$TASK" --episodes 10 --videos 2 --camera corner2 \
  --out "$OUT/evaluate" --overwrite
echo "videos:  $OUT/evaluate/videos/"
echo "metrics: $OUT/evaluate/eval_info.json, $OUT/evaluate/metrics.csv, $OUT/finetune/metrics.csv"
echo "plots:   $OUT/evaluate/plots/"
