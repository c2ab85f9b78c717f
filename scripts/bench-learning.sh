#!/usr/bin/env bash
# The learning benchmark (not a CI test): trains with the defaults on `coast` for MINUTES minutes
# (default 30), then evaluates the untrained network (same architecture, fresh weights) and the
# final checkpoint over the same evaluation runs, and prints both with the targets of issue 12:
# final mean distance per run >= 4x the untrained one's, and final mean speed >= 50 km/h (the
# collapse rule and the mean over seeds are scripts/bench-seeds.sh's).
#
#   scripts/bench-learning.sh [MINUTES] [extra rally train flags...]
#
# RALLY_BIN picks the binary (default: target/release/rally, built first). EVAL_RUNS (20) and
# EVAL_MAX_STEPS (3000, 100 s of game time) size the evaluation; NAME names the run folder. Writes the plots of the run
# to runs/<name>/plots/.
set -euo pipefail
cd "$(dirname "$0")/.."
minutes="${1:-30}"
shift || true
if [[ -z "${RALLY_BIN:-}" ]]; then
    cargo build --release -p rally
    RALLY_BIN=target/release/rally
fi
runs="${EVAL_RUNS:-20}"
max_steps="${EVAL_MAX_STEPS:-3000}"
name="${NAME:-bench-coast-$(date -u +%Y%m%d-%H%M%S)}"
run="runs/$name"

"$RALLY_BIN" train --track coast --minutes "$minutes" --name "$name" --no-progress "$@"
for which in untrained final; do
    flag=()
    [[ "$which" == untrained ]] && flag=(--untrained)
    "$RALLY_BIN" eval --checkpoint "$run" --which newest --track coast --runs "$runs" --respawn random \
        --max-frames "$max_steps" --seed 1 --out "$run/eval/$which" "${flag[@]}"
done
if "$RALLY_BIN" help plot > /dev/null 2>&1; then
    "$RALLY_BIN" plot "$run"
fi

python3 - "$run" <<'PY'
import csv, json, sys
run = sys.argv[1]
def figures(which):
    return json.load(open(f"{run}/eval/{which}/summary.json"))["figures"]
u, f = figures("untrained"), figures("final")
def show(label, x):
    hits = "n/a" if x["hits_per_km"] is None else f'{x["hits_per_km"]:.2f}'
    print(f'{label:>10}: {x["mean_distance_m"]:8.1f} m/run  {x["mean_speed_kmh"]:6.1f} km/h  '
          f'{hits:>6} hits/km  {x["crashes"]:3d} crashes in {x["runs"]} runs')
show("untrained", u)
show("final", f)
ratio = f["mean_distance_m"] / u["mean_distance_m"] if u["mean_distance_m"] > 0 else float("inf")
print(f'distance ratio final/untrained: {ratio:.2f} (target >= 4): {"PASS" if ratio >= 4 else "FAIL"}')
print(f'final mean speed {f["mean_speed_kmh"]:.1f} km/h (target >= 50): '
      f'{"PASS" if f["mean_speed_kmh"] >= 50 else "FAIL"}')
rows = list(csv.DictReader(open(f"{run}/metrics.csv")))
rates = [float(r["env_steps_per_s"]) for r in rows[len(rows) // 2:]]
if rates:
    print(f"training: {rows[-1]['env_steps']} env steps, version {rows[-1]['version']}, "
          f"{sum(rates) / len(rates):.1f} env steps/s (second half)")
PY
