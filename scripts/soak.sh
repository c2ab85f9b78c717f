#!/usr/bin/env bash
# Soak: runs `rally train` (its defaults, track coast) for MINUTES (default 60) and samples the
# memory of every process of the run once a minute into a CSV, then prints per process the
# min/max/last resident set and its growth from minute 10 to the end (docs/reliability.md).
#
#   scripts/soak.sh [MINUTES] [extra `rally train` flags...]
#
# `rally train` is one process (learner, actor and game servers are threads of it); any child
# processes it starts are sampled too. Environment: RALLY (the binary; default
# target/debug/rally), SOAK_DIR (where the run folder, the log and memory.csv go; default
# runs/soak-<UTC timestamp>), SOAK_INTERVAL_S (seconds between samples; default 60).
set -euo pipefail
cd "$(dirname "$0")/.."
minutes=${1:-60}
shift || true
rally=${RALLY:-target/debug/rally}
interval=${SOAK_INTERVAL_S:-60}
stamp=$(date -u +%Y%m%dT%H%M%SZ)
dir=${SOAK_DIR:-runs/soak-$stamp}
if [[ ! -x $rally ]]; then
    echo "soak: $rally is missing: build it first (cargo build -p rally)" >&2
    exit 1
fi
if ! [[ $minutes =~ ^[0-9]+([.][0-9]+)?$ ]] || [[ $minutes == 0 ]]; then
    echo "soak: MINUTES must be a positive number, got '$minutes'" >&2
    exit 2
fi
mkdir -p "$dir"
csv=$dir/memory.csv
echo "minute,utc,pid,process,rss_kib,peak_rss_kib,threads" >"$csv"  # minute: since the start

"$rally" train --track coast --minutes "$minutes" --no-progress --name "soak-$stamp" \
    --runs-dir "$dir" "$@" >"$dir/train.log" 2>&1 &
train=$!
echo "soak: rally train pid $train for $minutes min; log $dir/train.log, samples $csv"
# Stop the run with this script (Ctrl-C, kill): the learner writes its checkpoint on SIGTERM.
trap 'kill -TERM $train 2>/dev/null || true' INT TERM

# The run's process and its descendants, one pid a line.
tree() {
    local pid=$1
    echo "$pid"
    for child in $(ps -o pid= --ppid "$pid" 2>/dev/null); do
        tree "$child"
    done
}

# One CSV row per process: VmRSS, VmHWM (peak) and Threads from /proc/<pid>/status.
sample() {
    local minute utc pid name
    minute=$(awk -v s="$1" -v i="$interval" 'BEGIN { printf "%g", s * i / 60 }')
    utc=$(date -u +%H:%M:%S)
    for pid in $(tree "$train"); do
        [[ -r /proc/$pid/status ]] || continue
        name=$(tr '\0' ' ' <"/proc/$pid/cmdline" | awk '{ n = split($1, p, "/"); print p[n] "-" $2 }')
        awk -v m="$minute" -v t="$utc" -v p="$pid" -v n="$name" '
            /^VmRSS:/ { rss = $2 } /^VmHWM:/ { hwm = $2 } /^Threads:/ { th = $2 }
            END { if (rss != "") printf "%s,%s,%s,%s,%s,%s,%s\n", m, t, p, n, rss, hwm, th }' \
            "/proc/$pid/status" >>"$csv" || true
    done
}

started=$(date +%s)
samples=0
while kill -0 "$train" 2>/dev/null; do
    sample "$samples"
    samples=$((samples + 1))
    # Sleep to the next whole interval since the start, so samples do not drift.
    next=$((started + samples * interval))
    while kill -0 "$train" 2>/dev/null && (($(date +%s) < next)); do
        sleep 1
    done
done
status=0
wait "$train" || status=$?
echo "soak: rally train exited with $status after $(($(date +%s) - started)) s"
tail -n 3 "$dir/train.log"

echo
echo "process, samples, min/max/last RSS (MiB), growth from minute 10 to the end (MiB), peak RSS (MiB), threads last"
awk -F, 'NR > 1 {
        key = $4 " (pid " $3 ")"
        if (!(key in n)) { order[++keys] = key; min[key] = $5; max[key] = $5 }
        n[key]++
        if ($5 < min[key]) min[key] = $5
        if ($5 > max[key]) max[key] = $5
        last[key] = $5; peak[key] = $6; threads[key] = $7
        if ($1 >= 10 && !(key in at10)) at10[key] = $5
    }
    END {
        for (i = 1; i <= keys; i++) {
            k = order[i]
            growth = (k in at10) ? sprintf("%+.1f", (last[k] - at10[k]) / 1024) : "n/a (no minute 10)"
            printf "%s, %d, %.1f/%.1f/%.1f, %s, %.1f, %s\n", k, n[k], min[k] / 1024, max[k] / 1024,
                last[k] / 1024, growth, peak[k] / 1024, threads[k]
        }
    }' "$csv"
exit "$status"
