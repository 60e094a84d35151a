#!/usr/bin/env bash
# Issue 13's soak, which is also issue 16's long online run: the sim pipeline in lock-step
# (sim -> tracker -> learner, learning on) from a pre-trained table, with the tracker
# paused (SIGSTOP) and resumed (SIGCONT) every PERIOD seconds, until the sim has sent
# FRAMES frames. Writes to OUT: the supervisor's log, mem.csv (VmRSS of every process every
# 10 s), warnings.txt (warning lines per kind, and the most in any 10 s), and the frozen
# headless evaluation of the table before and after. Run from the repository root after
# `cargo build --release --workspace --bins`:
#     tests/benches/soak.sh TABLE_DIR OUT_DIR [FRAMES] [OBJECTS] [CAMERA] [PERIOD_S] [PAUSE_S]
#     tests/benches/soak.sh runs/pre /tmp/soak 2000000 10 flat 20 2
set -euo pipefail
table=${1:?usage: soak.sh TABLE_DIR OUT_DIR [FRAMES] [OBJECTS] [CAMERA] [PERIOD_S] [PAUSE_S]}
out=${2:?usage: soak.sh TABLE_DIR OUT_DIR [FRAMES] [OBJECTS] [CAMERA] [PERIOD_S] [PAUSE_S]}
frames=${3:-2000000} objects=${4:-10} camera=${5:-flat} period=${6:-20} pause=${7:-2}
bin=$(realpath "${BIN:-target/release}")
[ -f "$table/q.npy" ] || { echo "soak.sh: $table/q.npy: expected a table written by pushq-learner train" >&2; exit 2; }
mkdir -p "$out"
out=$(realpath "$out")
# The binaries are copied so that a rebuild during a long run cannot replace them.
mkdir -p "$out/bin"
for b in pushq-sim pushq-tracker pushq-learner pushq-supervisor; do cp "$bin/$b" "$out/bin/"; done
domain="soak-$$"
cat >"$out/launch.toml" <<TOML
domain = "$domain"
status_interval_s = 10.0
grace_period_s = 3.0
[[process]]
name = "sim"
program = "$out/bin/pushq-sim"
args = ["--pace", "lockstep", "--camera", "$camera", "--objects", "$objects", "--frames", "$frames"]
ready = ["pushq/frames"]
restart = "never"
[[process]]
name = "tracker"
program = "$out/bin/pushq-tracker"
args = []
ready = ["pushq/state"]
restart = "on-failure"
[[process]]
name = "learner"
program = "$out/bin/pushq-learner"
args = ["run", "--out", "$out/table", "--table", "$(realpath "$table")", "--window", "2500", "--checkpoint-s", "30"]
restart = "never"
TOML

evaluate() { # $1 = table dir, $2 = name
    "$out/bin/pushq-learner" train --quiet --init "$1" --alpha 1e-9 --objects "$objects" \
        --steps 1000000 --out "$out/eval-$2" | tail -1 | tee "$out/eval-$2.txt"
}
evaluate "$table" before

"$out/bin/pushq-supervisor" "$out/launch.toml" >"$out/log" 2>&1 &
sup=$!
echo "t_s,process,pid,vm_rss_kb" >"$out/mem.csv"
start=$(date +%s) next_pause=$((start + period)) next_mem=$start pauses=0
pid_of() { grep -o "started $1 (pid [0-9]*)" "$out/log" | tail -1 | grep -o '[0-9]*' || true; }
while kill -0 "$sup" 2>/dev/null; do
    now=$(date +%s)
    if [ "$now" -ge "$next_mem" ]; then
        for p in sim tracker learner; do
            pid=$(pid_of $p)
            rss=$(awk '/VmRSS/ {print $2}' "/proc/$pid/status" 2>/dev/null || true)
            [ -n "$rss" ] && echo "$((now - start)),$p,$pid,$rss" >>"$out/mem.csv"
        done
        next_mem=$((now + 10))
    fi
    if [ "$now" -ge "$next_pause" ]; then
        pid=$(pid_of tracker)
        if [ -n "$pid" ] && kill -STOP "$pid" 2>/dev/null; then
            sleep "$pause"
            kill -CONT "$pid" 2>/dev/null || true
            pauses=$((pauses + 1))
        fi
        next_pause=$(($(date +%s) + period))
    fi
    sleep 1
done
wait "$sup" && status=0 || status=$?
elapsed=$(($(date +%s) - start))
echo "supervisor exit $status after $elapsed s, $pauses tracker pauses of $pause s" | tee "$out/summary.txt"

# Warning lines by kind (the text after the level, digits folded), and the most of each
# kind in any 10 s bucket of the log's own timestamps.
grep ' WARN ' "$out/log" | sed -E 's/^\[([a-z]+)\] ([0-9T:-]+)\.[0-9]+Z +WARN ([^ ]+) (.*)$/\2 \1 \3 \4/' |
    awk '{ t=substr($1,1,18); $1=""; k=$0; gsub(/[0-9]+(\.[0-9]+)?/, "N", k); n[k]++; b[k" @"t]++ }
         END { for (x in n) { m=0; for (y in b) if (index(y, x" @")==1 && b[y]>m) m=b[y]; printf "%6d lines, at most %d in 10 s:%s\n", n[x], m, x } }' |
    sort -rn >"$out/warnings.txt" || true
cat "$out/warnings.txt"
awk -F, 'NR>1 { if (!($2 in first)) first[$2]=$4; last[$2]=$4; if ($4>max[$2]) max[$2]=$4 }
         END { for (p in first) printf "%s VmRSS first %d kB, last %d kB, max %d kB\n", p, first[p], last[p], max[p] }' \
    "$out/mem.csv" | tee -a "$out/summary.txt"
grep -o 'avg reward [0-9.]*' "$out/log" | awk '{print $3}' >"$out/windows.txt" || true
evaluate "$out/table" after
echo "before: $(cat "$out/eval-before.txt")" >>"$out/summary.txt"
echo "after: $(cat "$out/eval-after.txt")" >>"$out/summary.txt"
exit "$status"
