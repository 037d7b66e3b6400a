#!/usr/bin/env bash
# The main job on a small built-in default, end to end on one MetaWorld task (5–9 minutes on 2 CPU cores
# after setup), with every default as it ships: collect scripted + noisy-scripted data → pretrain the agent
# offline (recipe offline-to-online, preset small) → fine-tune it online with MPPI → evaluate it on 20 unseen
# seeds beside its prior policy and the scripted expert, with videos, metrics and plots.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
DCWM=.venv/bin/dcwm
TASK=${TASK:-mw/reach-v3}
NAME=${TASK#mw/}
OUT=${OUT:-runs/quickstart}
START=$(date +%s)
$DCWM doctor
$DCWM collect --task "$TASK" --episodes 20 --format hdf5,mcap --out "$OUT/data" --overwrite
$DCWM collect --task "$TASK" --episodes 20 --seed 1000 --noise 0.3 --out "$OUT/data" --overwrite
$DCWM datasets validate "$OUT/data/${NAME}_scripted.mcap"
$DCWM pretrain --dataset "$OUT/data/${NAME}_scripted.hdf5" --dataset "$OUT/data/${NAME}_scripted-n0.3.hdf5" \
  --out "$OUT/pretrain" --overwrite
$DCWM finetune --checkpoint "$OUT/pretrain" --steps 2000 --eval-every 2000 --eval-episodes 3 --out "$OUT/finetune" --overwrite
$DCWM evaluate --checkpoint "$OUT/finetune" --episodes 20 --videos 2 --out "$OUT/evaluate" --overwrite
echo "pipeline: $(( ($(date +%s) - START) / 60 )) min $(( ($(date +%s) - START) % 60 )) s after setup"
echo "videos:  $OUT/evaluate/videos/"
echo "metrics: $OUT/evaluate/eval_info.json, $OUT/evaluate/metrics.csv, $OUT/finetune/metrics.csv"
echo "plots:   $OUT/evaluate/plots/"
