#!/bin/bash
# The sweep that chose the unpublished step and dead zone (docs/reproduction.md):
# step 1.5–4 grid cells x dead zone 0.5–4 steps (the whole range the world accepts),
# 3·10⁶ steps a run at N = 10, seeds given as arguments (default 1 2; the committed
# sweep.csv also has seeds 3 4 at 3 cells). Writes one folder per run under $OUT and
# prints plateau, take-off (half plateau) and convergence (90 %) per run with
# analyse.py; shape.py sweep.csv gives each configuration's mean take-off and shape error.
# Dead zones of 2.5–4 steps were added after the default was chosen (docs/reproduction.md).
set -euo pipefail
OUT=${OUT:-runs/sweep}
SEEDS=${*:-1 2}
mkdir -p "$OUT"
cell=$(python3 -c 'print(764 * 0.185 / 193)')
for st in 1.5 2 2.5 3 3.5 4; do
  for dz in 0.5 1 1.5 2 2.5 3 3.5 4; do
    name="step$st-dz$dz"
    # Both rounded to 4 decimals; 4 steps is rounded down, to stay within the bound.
    python3 -c "import math; c=$cell; s=float(f'{$st*c:.4f}'); d=min(float(f'{$dz*$st*c:.4f}'), math.floor(4*s*1e4)/1e4); print(f'[world]\nstep = {s:.4f}\ndead_zone = {d:.4f}')" > "$OUT/$name.toml"
    for seed in $SEEDS; do
      target/release/pushq-learner train --quiet --config "$OUT/$name.toml" \
        --steps 3000000 --seed "$seed" --out "$OUT/$name-s$seed" &
    done
    wait
  done
done
python3 "$(dirname "$0")/analyse.py" "$OUT"
