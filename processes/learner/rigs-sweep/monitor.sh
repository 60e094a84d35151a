#!/bin/bash
# Stops run DIR (K rigs) with SIGINT to its supervisor once its 10 k-frame centred
# average has crossed 90 % of PLATEAU (and 5 k frames per rig past it are in).
# Usage: monitor.sh NAME K PLATEAU (NAME as runs/rigs-sweep/NAME, e.g. q-4)
S=$(cd "$(dirname "$0")" && pwd)
cd "$S/../../../runs/rigs-sweep"
N=$1; K=$2; P=$3
while sleep 20; do
  [ -f $N/curve.csv ] || continue
  out=$(python3 "$S/analyse.py" $P 10000 $N:$K)
  case "$out" in *to-90%=None*) ;; *) echo "$(date +%T) $out"; pid=$(pgrep -f "^${PUSHQ_BIN:-/tmp/rigbin}/pushq-supervisor runs/rigs-sweep/$N/launch.toml$"); echo "SIGINT supervisor pid $pid"; kill -INT $pid; exit 0;; esac
  grep -q "^rc=" $N/info.txt 2>/dev/null && { echo "$(date +%T) ended without crossing: $out"; exit 0; }
done
