#!/usr/bin/env bash
# What `cpus` and `priority` buy under load (issue 13): the sim pipeline at camera pace
# (sim 25 frames/s -> tracker -> learner, frozen and greedy on one table) under two CPU-bound
# `yes` processes, alternating runs without and with `cpus = [CPU]` and `priority = 50` on
# sim, tracker and learner, each measured by pushq-profile; prints one line per run
# (frame -> command p50 / p99) and the medians. Run from the repository root, as root (or
# with CAP_SYS_NICE) for SCHED_FIFO, after `cargo build --release --workspace --bins`:
#     tests/benches/placement.sh 2 40 1        # RUNS_PER_VARIANT SECONDS CPU
set -euo pipefail
runs=${1:-2}
secs=${2:-40}
cpu=${3:-1}
bin=$(realpath "${BIN:-target/release}")
work=$(mktemp -d /tmp/pushq-placement.XXXXXX)
"$bin/pushq-learner" train --quiet --steps 1500000 --out "$work/table" >/dev/null

one_run() { # $1 = run index, $2 = placed (0/1)
    local d="pl-$$-$1-$2" dir="$work/run-$1-$2" place=""
    mkdir -p "$dir"
    [ "$2" = 1 ] && place="cpus = [$cpu]
priority = 50"
    cat >"$dir/launch.toml" <<TOML
domain = "$d"
status_interval_s = 60.0
grace_period_s = 3.0
[[process]]
name = "sim"
program = "$bin/pushq-sim"
args = ["--pace", "realtime", "--fps", "25"]
ready = ["pushq/frames"]
restart = "never"
$place
[[process]]
name = "tracker"
program = "$bin/pushq-tracker"
args = []
ready = ["pushq/state"]
restart = "never"
$place
[[process]]
name = "learner"
program = "$bin/pushq-learner"
args = ["run", "--frozen", "--epsilon", "0", "--table", "$work/table", "--out", "$dir/learner"]
ready = ["pushq/command"]
restart = "never"
$place
TOML
    "$bin/pushq-supervisor" "$dir/launch.toml" >"$dir/supervisor.log" 2>&1 &
    local sup=$!
    sleep 4
    "$bin/pushq-profile" --domain "$d" --duration "$secs" --quiet --out "$dir/profile" >/dev/null 2>"$dir/profile.log"
    kill -INT "$sup"
    wait "$sup" || true
    echo "$1 $2 $dir/profile/summary.json" >>"$work/runs.txt"
}
yes >/dev/null &
load1=$!
yes >/dev/null &
load2=$!
trap 'kill $load1 $load2 2>/dev/null || true' EXIT
for i in $(seq 1 "$runs"); do
    one_run "$i" 0
    one_run "$i" 1
done
grep -h "SCHED_FIFO\|priority" "$work"/run-*-1/supervisor.log | sort -u | head -3 || true
/usr/bin/python3 - "$work/runs.txt" "$cpu" <<'PY'
import json, statistics, sys
rows = {"0": [], "1": []}
print(f"camera pace under two `yes` loads: run, placement, chains, frame -> command p50 / p99 ms")
for line in open(sys.argv[1]):
    run, placed, path = line.split()
    s = json.load(open(path))
    e2e = next(st for st in s["stages"] if st["name"] == "e2e_command")
    r = (e2e["p50_us"] / 1e3, e2e["p99_us"] / 1e3)
    rows[placed].append(r)
    label = f"cpus=[{sys.argv[2]}] priority=50" if placed == "1" else "none"
    print(f"{run:>3} {label:>24} {e2e.get('count', '-'):>6} {r[0]:7.3f} {r[1]:7.3f}")
for v, name in (("0", "without"), ("1", "with")):
    m = [statistics.median(c) for c in zip(*rows[v])]
    print(f"median {name:>7} placement ({len(rows[v])} runs): p50 {m[0]:.3f} ms, p99 {m[1]:.3f} ms")
p99 = statistics.median(r[1] for r in rows["1"])
print(f"goal with placement: p99 {p99:.3f} ms <= 2 ms: {'PASS' if p99 <= 2.0 else 'FAIL'}")
PY
echo "work folder: $work"
