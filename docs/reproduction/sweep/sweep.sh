#!/bin/bash
# The sweep that chose the unpublished step and dead zone (docs/reproduction.md):
# step 1.5–4 grid cells x dead zone 0.5–2 steps, 3·10⁶ steps a run at N = 10, seeds
# given as arguments (default 1 2). Writes one folder per run under $OUT and prints
# plateau, take-off (half plateau) and convergence (90 %) per run with analyse.py.
set -euo pipefail
OUT=${OUT:-runs/sweep}
SEEDS=${*:-1 2}
mkdir -p "$OUT"
cell=$(python3 -c 'print(764 * 0.185 / 193)')
for st in 1.5 2 2.5 3 3.5 4; do
  for dz in 0.5 1 1.5 2; do
    name="step$st-dz$dz"
    python3 -c "c=$cell; print(f'[world]\nstep = {$st*c:.4f}\ndead_zone = {$dz*$st*c:.4f}')" > "$OUT/$name.toml"
    for seed in $SEEDS; do
      target/release/pushq-learner train --quiet --config "$OUT/$name.toml" \
        --steps 3000000 --seed "$seed" --out "$OUT/$name-s$seed" &
    done
    wait
  done
done
python3 "$(dirname "$0")/analyse.py" "$OUT"
