#!/usr/bin/env bash
# The main job on a small built-in default: set up, then collect scripted MetaWorld data to HDF5 and MCAP
# (with a camera), inspect and validate it. Later stages (pretrain, finetune, evaluate) join this chain.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
DCWM=.venv/bin/dcwm
OUT=${OUT:-datasets/quickstart}
$DCWM doctor
$DCWM collect --task mw/reach-v3 --policy scripted --episodes 10 --seed 0 --noise 0.1 \
  --format hdf5,mcap --cameras corner2 --image-size 64 --out "$OUT" --overwrite
$DCWM datasets inspect "$OUT/reach-v3_scripted-n0.1.mcap"
$DCWM datasets validate "$OUT/reach-v3_scripted-n0.1.hdf5"
echo "datasets written to $OUT/"
