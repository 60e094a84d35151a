#!/bin/sh
# Issue 23 item 5: train on W' alone vs randomised around W', evaluate frozen on W.
L=target/release/pushq-learner  # run from the repository root
set -e
for seed in 1 2 3; do
  nice -n 10 $L train --quiet --config launch/worlds/rig.toml --steps 4000000 --seed $seed --out runs/rig/alone-$seed
  nice -n 10 $L train --quiet --config docs/rig-world/randomised.toml --steps 4000000 --seed $seed --out runs/rig/random-$seed
  nice -n 10 $L train --quiet --config docs/rig-world/evaluation.toml --steps 4000000 --seed $seed --out runs/rig/own-$seed
  nice -n 10 $L train --quiet --steps 4000000 --seed $seed --out runs/rig/paper-$seed
  for t in alone random own paper; do
    echo "eval $t-$seed"
    nice -n 10 $L train --quiet --config docs/rig-world/evaluation.toml --init runs/rig/$t-$seed --frozen --steps 1000000 --seed 100$seed --out runs/rig/eval-$t-$seed
  done
  uptime
done
