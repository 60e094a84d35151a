#!/usr/bin/env bash
# What pushq-view costs the loop: alternating runs of the sim pipeline (sim -> tracker ->
# learner, frozen and greedy on one table) without and with `pushq-view --save` attached,
# each measured by pushq-profile; prints one line per run (frames/s, frame -> command p50
# and p99, load average) and the medians. Run from the repository root after
# `cargo build --release --workspace --bins`:
#     tests/benches/view_cost.sh lockstep 8 10      # PACE RUNS_PER_VARIANT SECONDS
#     tests/benches/view_cost.sh realtime 6 10
#     PIN=1 tests/benches/view_cost.sh lockstep 8 10  # chain on CPU 1, view and profiler on CPU 0
set -euo pipefail
pace=${1:-lockstep}
runs=${2:-6}
secs=${3:-10}
bin=target/release
chain=() side=()
if [ "${PIN:-0}" = 1 ]; then chain=(taskset -c 1) side=(taskset -c 0); fi
work=$(mktemp -d /tmp/pushq-view-cost.XXXXXX)
case $pace in
lockstep) sim_args='"--pace", "lockstep"' ;;
realtime) sim_args='"--pace", "realtime", "--fps", "25"' ;;
*) echo "view_cost.sh: pace $pace: expected lockstep or realtime" >&2; exit 2 ;;
esac
"$bin/pushq-learner" train --quiet --steps 1500000 --out "$work/table" >/dev/null

median() { sort -g | awk '{a[NR]=$1} END {print (NR%2 ? a[(NR+1)/2] : (a[NR/2]+a[NR/2+1])/2)}'; }

one_run() { # $1 = run index, $2 = with view (0/1)
    local d="vc-$$-$1-$2" dir="$work/run-$1-$2"
    mkdir -p "$dir"
    cat >"$dir/launch.toml" <<TOML
domain = "$d"
status_interval_s = 60.0
grace_period_s = 3.0
[[process]]
name = "sim"
program = "pushq-sim"
args = [$sim_args]
ready = ["pushq/frames"]
restart = "never"
[[process]]
name = "tracker"
program = "pushq-tracker"
args = []
ready = ["pushq/state"]
restart = "never"
[[process]]
name = "learner"
program = "pushq-learner"
args = ["run", "--frozen", "--epsilon", "0", "--table", "$work/table", "--out", "$dir/learner"]
ready = ["pushq/command"]
restart = "never"
TOML
    "${chain[@]}" "$bin/pushq-supervisor" "$dir/launch.toml" >"$dir/supervisor.log" 2>&1 &
    local sup=$!
    sleep 3
    local view=
    if [ "$2" = 1 ]; then
        "${side[@]}" "$bin/pushq-view" --domain "$d" --save "$dir/view.rrd" --table none >"$dir/view.log" 2>&1 &
        view=$!
    fi
    sleep 2
    local load
    load=$(cut -d' ' -f1 /proc/loadavg)
    "${side[@]}" "$bin/pushq-profile" --domain "$d" --duration "$secs" --quiet --out "$dir/profile" >/dev/null 2>"$dir/profile.log"
    [ -n "$view" ] && kill -INT "$view" && wait "$view" || true
    kill -INT "$sup"
    wait "$sup" || true
    echo "$1 $2 $load $dir/profile/summary.json" >>"$work/runs.txt"
}
for i in $(seq 1 "$runs"); do
    one_run "$i" 0
    one_run "$i" 1
done
python3 - "$work/runs.txt" "$pace" "${PIN:-0}" <<'PY'
import json, statistics, sys
rows = {"0": [], "1": []}
print(f"pace {sys.argv[2]}, pinned {sys.argv[3]}: run, view, load (1 min), frames/s, frame -> command p50 / p99 ms")
for line in open(sys.argv[1]):
    run, view, load, path = line.split()
    s = json.load(open(path))
    e2e = next(st for st in s["stages"] if st["name"] == "e2e_command")
    r = (s["received"]["states"] / s["duration_s"], e2e["p50_us"] / 1e3, e2e["p99_us"] / 1e3)
    rows[view].append(r)
    print(f"{run:>3} {'view' if view == '1' else '-':>4} {load:>5} {r[0]:9.1f} {r[1]:7.3f} {r[2]:7.3f}")
med = {v: [statistics.median(c) for c in zip(*rs)] for v, rs in rows.items()}
for v, name in (("0", "without"), ("1", "with")):
    m = med[v]
    print(f"median {name:>7} view ({len(rows[v])} runs): {m[0]:9.1f} frames/s, p50 {m[1]:.3f} ms, p99 {m[2]:.3f} ms")
ch = [100 * (med["1"][k] / med["0"][k] - 1) for k in range(3)]
print(f"change with the view: frames/s {ch[0]:+.1f} %, p50 {ch[1]:+.1f} %, p99 {ch[2]:+.1f} %")
PY
echo "work folder: $work"
