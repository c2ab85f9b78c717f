#!/usr/bin/env bash
# The throughput benchmark (not a CI test): in one run, the compute limit (what acting and the
# A3C update of one env step cost one core, `rally bench compute`) and `rally train`'s end-to-end
# env steps/s, so that their ratio shows what the games, the bridge, the bus and the learner
# cost; plus gradients/s received vs applied, bytes per update, staleness and the latency from
# the learner publishing weights to a worker holding them decoded.
#
#   scripts/bench-throughput.sh [MINUTES] [extra rally train flags, e.g. --encoder paper]
#
# RALLY_BIN picks the binary (default: target/release/rally, built first). ENCODER (mnih) is
# passed to both; T_MAX (20, rally train's default) to the compute limit.
set -euo pipefail
cd "$(dirname "$0")/.."
minutes="${1:-3}"
shift || true
if [[ -z "${RALLY_BIN:-}" ]]; then
    cargo build --release -p rally
    RALLY_BIN=target/release/rally
fi
encoder="${ENCODER:-mnih}"
name="bench-throughput-$(date -u +%Y%m%d-%H%M%S)"
out=$(mktemp)
trap 'rm -f "$out"' EXIT
compute=$("$RALLY_BIN" bench compute --encoder "$encoder" --t-max "${T_MAX:-20}")
echo "$compute"
limit=$(sed -n 's/^= \([0-9.]*\) env steps\/s per core.*/\1/p' <<< "$compute")
"$RALLY_BIN" train --track coast --minutes "$minutes" --name "$name" --no-progress \
    --encoder "$encoder" "$@" | tee "$out"
python3 - "runs/$name/metrics.csv" "$limit" "$(nproc)" "$out" <<'PY'
import csv, re, sys
path, per_core, cores, out = sys.argv[1], float(sys.argv[2]), int(sys.argv[3]), sys.argv[4]
rows = list(csv.DictReader(open(path)))
half = rows[len(rows) // 2:]
mean = lambda key: sum(float(r[key]) for r in half) / len(half)
steps = mean("env_steps_per_s")
limit = per_core * cores
print(f"end to end: {steps:.1f} env steps/s (second half of the run)")
print(f"compute limit: {per_core:.1f} env steps/s per core x {cores} cores = {limit:.1f}; "
      f"ratio {steps / limit:.2f}")
dt = float(half[-1]["uptime_s"]) - float(half[0]["uptime_s"])
for key in ("gradients_received", "updates_applied"):
    if key in half[-1]:
        rate = (float(half[-1][key]) - float(half[0][key])) / dt if dt > 0 else 0.0
        print(f"{key.replace('_', ' ')}: {rate:.1f}/s")
print(f"bytes per update: {mean('bytes_per_update') / 1e3:.1f} kB; "
      f"mean staleness {mean('mean_staleness'):.2f} versions")
for line in open(out):
    if line.startswith("bus:"):
        print(line.strip())
PY
