#!/bin/bash
# Issue 27, point "Fig. 8 rise bin noise": q-learning on calibrated.toml from an empty table,
# 2·10⁶ steps (enough for every Fig. 8 bin), seeds $SEEDS (default 21-220: none of them is a
# reported seed 1-3 or a calibration seed 11-12), one run at a time. Writes
# $OUT/s<seed>/curve.csv (q.npy removed); a run already there is skipped.
#   RAYON_NUM_THREADS=1 nice -n 19 seeds.sh
set -euo pipefail
OUT=${OUT:-runs/calib-bins}
SEEDS=${SEEDS:-$(seq 21 220)}
C=docs/reproduction/calibration/calibrated.toml
mkdir -p "$OUT"
for seed in $SEEDS; do
  run="$OUT/s$seed"
  [ -f "$run/curve.csv" ] && continue
  "${BIN:-target/release/pushq-learner}" train --quiet --config "$C" --steps 2000000 --seed "$seed" --out "$run"
  rm -f "$run/q.npy"
done
