#!/usr/bin/env bash
# The CUDA benchmark, for a machine with an NVIDIA GPU and a CUDA libtorch (not a CI test):
#  1. `rally doctor` (which libtorch, whether CUDA is visible, what --device auto picks);
#  2. the batched compute limit on the CPU and on CUDA, `rally bench compute --batch E` for E in
#     $BATCHES, in one run so that the two compare as ratios;
#  3. a short end-to-end `rally train --device cuda` (MINUTES, default 2) with E = $ENVS games
#     per worker and $WORKERS workers, its status line and env steps/s.
#
#   scripts/bench-gpu.sh [MINUTES]
#
# RALLY_BIN picks the binary (default: target/release/rally, built first); ENCODER (mnih).
# Put the figures in docs/results.md ("Throughput") with the card named (nvidia-smi's first line is printed).
set -euo pipefail
cd "$(dirname "$0")/.."
minutes="${1:-2}"
if [[ -z "${RALLY_BIN:-}" ]]; then
    cargo build --release -p rally
    RALLY_BIN=target/release/rally
fi
encoder="${ENCODER:-mnih}"
nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv,noheader || true
"$RALLY_BIN" doctor
"$RALLY_BIN" bench compute --device cuda --batch 1 --updates 2 > /dev/null || {
    echo "bench-gpu: libtorch sees no CUDA device; nothing to measure" >&2
    exit 1
}
for batch in ${BATCHES:-1 4 16 64}; do
    for device in cpu cuda; do
        "$RALLY_BIN" bench compute --encoder "$encoder" --device "$device" --batch "$batch" | head -1
    done
done
name="bench-gpu-$(date -u +%Y%m%d-%H%M%S)"
"$RALLY_BIN" train --track coast --minutes "$minutes" --name "$name" --no-progress \
    --encoder "$encoder" --device cuda --workers "${WORKERS:-8}" --envs-per-worker "${ENVS:-16}"
python3 - "runs/$name/metrics.csv" <<'PY'
import csv, sys
rows = list(csv.DictReader(open(sys.argv[1])))
half = rows[len(rows) // 2:]
mean = lambda key: sum(float(r[key]) for r in half) / len(half)
print(f"end to end on CUDA: {mean('env_steps_per_s'):.1f} decisions/s, "
      f"{mean('updates_per_s'):.1f} updates/s, staleness {mean('mean_staleness'):.2f} (second half)")
PY
