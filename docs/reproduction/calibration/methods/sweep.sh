#!/bin/bash
# Issue 27, point "dyna or ps at N = 10 within 3 % of q": `pushq-learner train` on
# calibrated.toml, one run at a time. Each line of the file $1 is
#   NAME SEED STEPS FLAGS...      e.g.  dyna-h30 11 600000 --method dyna --model-outcomes 30
# and writes $OUT/NAME-sSEED/curve.csv (q.npy removed); a run already there is skipped.
# Then: target/release/examples/curve_stats $OUT/* (plateau, convergence step).
#   RAYON_NUM_THREADS=1 nice -n 19 sweep.sh runs.txt
set -euo pipefail
OUT=${OUT:-runs/calib-methods}
C=docs/reproduction/calibration/calibrated.toml
mkdir -p "$OUT"
while read -r name seed steps flags; do
  [ -z "$name" ] || [ "${name:0:1}" = "#" ] && continue
  run="$OUT/$name-s$seed"
  [ -f "$run/curve.csv" ] && continue
  # shellcheck disable=SC2086
  "${BIN:-target/release/pushq-learner}" train --quiet --config "$C" --steps "$steps" --seed "$seed" \
    --out "$run" $flags
  rm -f "$run/q.npy"
done < "$1"
