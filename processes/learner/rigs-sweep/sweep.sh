#!/bin/bash
# Several rigs, one table: K lock-step sim rigs (flat camera) under one supervisor, one
# learner serving them all, from an empty table. Usage: sweep.sh METHOD K FRAMES_PER_RIG
set -u
cd "$(dirname "$0")/../../.."
M=$1; K=$2; F=$3
D=runs/rigs-sweep/$M-$K
rm -rf $D; mkdir -p $D
# The binaries (a copy, so that a rebuild during a sweep does not replace them).
B=${PUSHQ_BIN:-/tmp/rigbin}
NAME=rs-$M-$K
{
echo "domain = \"$NAME\""
echo 'status_interval_s = 10.0'
echo 'grace_period_s = 5.0'
RD=""
for r in $(seq 1 $K); do
  if [ $r = 1 ]; then DOM=""; DN=$NAME; else DN=$NAME-r$r; DOM="\"--domain\", \"$DN\", "; fi
  RD="$RD\"--rig-domain\", \"$DN\", "
  echo "[[process]]"
  echo "name = \"sim$r\""
  echo "program = \"$B/pushq-sim\""
  echo "args = [$DOM\"--pace\", \"lockstep\", \"--camera\", \"flat\", \"--seed\", \"$((10+r))\", \"--frames\", \"$F\"]"
  [ $r = 1 ] && echo 'ready = ["pushq/frames"]'
  echo 'restart = "never"'
  echo "[[process]]"
  echo "name = \"tracker$r\""
  echo "program = \"$B/pushq-tracker\""
  echo "args = [${DOM%, }]"
  [ $r = 1 ] && echo 'ready = ["pushq/state"]'
  echo 'restart = "on-failure"'
done
echo "[[process]]"
echo 'name = "learner"'
echo "program = \"$B/pushq-learner\""
echo "args = [\"run\", \"--fresh\", \"--method\", \"$M\", \"--window\", \"1000\", \"--checkpoint-s\", \"30\", \"--out\", \"$D\", ${RD%, }]"
echo 'restart = "never"'
} > $D/launch.toml
echo "start $(date +%T) $(uptime)" > $D/info.txt
/usr/bin/time -v $B/pushq-supervisor $D/launch.toml > $D/supervisor.log 2>&1
echo "rc=$? end $(date +%T) $(uptime)" >> $D/info.txt
