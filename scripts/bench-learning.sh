#!/usr/bin/env bash
# Trains with the defaults on `coast` for a fixed time and prints, from the run's metrics.csv,
# the driving figures of the first finished runs (the untrained policy) and of the last ones.
# Not a CI test: it takes MINUTES minutes (default 30).
#
#   scripts/bench-learning.sh [MINUTES] [extra rally train flags...]
#
# Both figures average the learner's rolling window of finished training runs
# (learner.stats_window, 50 runs): the first full window is the untrained policy, the last
# window the trained one. Runs sample from the policy, as in training.
set -euo pipefail
cd "$(dirname "$0")/.."
minutes="${1:-30}"
shift || true
name="bench-coast-$(date -u +%Y%m%d-%H%M%S)"
cargo build --release -p rally
./target/release/rally train --track coast --minutes "$minutes" --name "$name" --no-progress "$@"
csv="runs/$name/metrics.csv"
python3 - "$csv" <<'PY'
import csv, sys
rows = list(csv.DictReader(open(sys.argv[1])))
if not rows:
    sys.exit(f"{sys.argv[1]}: no status rows")
window = 50
first = next((r for r in rows if int(r["runs_total"]) >= window), None)
last = rows[-1]
def show(label, r):
    print(f"{label:>10}: {float(r['mean_distance_m']):8.1f} m/run {float(r['mean_speed_kmh']):6.1f} km/h "
          f"{float(r['hits_per_km']):6.2f} hits/km  (runs so far {r['runs_total']}, env steps {r['env_steps']}, version {r['version']})")
if first is None:
    sys.exit(f"fewer than {window} runs finished; train longer")
show("untrained", first)
show("final", last)
d0, d1 = float(first["mean_distance_m"]), float(last["mean_distance_m"])
if d0 > 0:
    print(f"distance ratio final/untrained: {d1 / d0:.2f}")
rates = [float(r["env_steps_per_s"]) for r in rows[len(rows)//2:]]
print(f"env steps/s (second half mean): {sum(rates)/len(rates):.1f}")
PY
