#!/bin/bash
# Issue 27's calibration runs (docs/reproduction.md, "Calibration on the whole of Fig. 8"):
# for every step length in $STEPS (grid cells) and dead zone in $DZS (steps of the magnet),
# `pushq-learner train` from an empty table, 3·10⁶ steps at N = 10, seeds $SEEDS (11 12),
# one run at a time. Writes $OUT/<pair>.toml and $OUT/<pair>-s<seed>/curve.csv (q.npy is
# removed: the loss needs the curve only); a run already there is skipped (runs are
# deterministic per seed). loss.py $OUT then gives each pair's loss.
#   STEPS="2 2.5 3 3.5 4" DZS="0 0.5 1 1.5 2 2.5 3 3.5 4" nice -n 19 calibrate.sh
set -euo pipefail
OUT=${OUT:-runs/calib}
SEEDS=${SEEDS:-11 12}
STEPS_RUN=${STEPS_RUN:-3000000}
mkdir -p "$OUT"
for st in $STEPS; do
  for dz in $DZS; do
    name="s$st-d$dz"
    # Both in mm, rounded to 4 decimals as sweep.sh does; 4 steps is rounded down, to
    # stay within the world's bound.
    python3 -c "import math; c=764*0.185/193; s=float(f'{$st*c:.4f}'); d=min(float(f'{$dz*$st*c:.4f}'), math.floor(4*s*1e4)/1e4); print(f'[world]\nstep = {s:.4f}\ndead_zone = {d:.4f}')" > "$OUT/$name.toml"
    for seed in $SEEDS; do
      run="$OUT/$name-s$seed"
      [ -f "$run/curve.csv" ] && continue
      target/release/pushq-learner train --quiet --config "$OUT/$name.toml" \
        --steps "$STEPS_RUN" --seed "$seed" --out "$run"
      rm -f "$run/q.npy"
    done
  done
done
