#!/usr/bin/env bash
# Learning per wall-clock with batched actors (not a CI test): for each seed of $SEEDS (0 1 2)
# and each games-per-worker E of $ENVS (1 4), scripts/bench-learning.sh MINUTES (default 30)
# with --seed S --envs-per-worker E, one after another on this machine; then, per E, the mean
# and the worst over the seeds of the final evaluation (distance per run, speed, hits per km,
# the ratio to the untrained network's distance) and of the training rate, and the curves of
# every run on one picture per figure (`rally plot RUN RUN ... --out`).
#
#   scripts/bench-batching.sh [MINUTES] [extra rally train flags...]
#
# RALLY_BIN, EVAL_RUNS and EVAL_MAX_STEPS as in bench-learning.sh. Results in
# runs/bench-batching-<UTC time>/ (summary.md, compare-*.png); say what else ran beside it.
set -euo pipefail
cd "$(dirname "$0")/.."
minutes="${1:-30}"
shift || true
if [[ -z "${RALLY_BIN:-}" ]]; then
    cargo build --release -p rally
    RALLY_BIN=target/release/rally
fi
export RALLY_BIN
stamp="$(date -u +%Y%m%d-%H%M%S)"
out="runs/bench-batching-$stamp"
mkdir -p "$out"
folders=()
for seed in ${SEEDS:-0 1 2}; do
    for e in ${ENVS:-1 4}; do
        name="bench-batching-$stamp-e$e-seed$seed"
        echo "== E=$e seed $seed: $name"
        NAME="$name" scripts/bench-learning.sh "$minutes" --seed "$seed" \
            --envs-per-worker "$e" "$@" | tee "$out/$name.txt" | grep -E 'untrained:|final:|ratio|training:'
        folders+=("runs/$name")
    done
done
"$RALLY_BIN" plot "${folders[@]}" --out "$out" > /dev/null
python3 - "$out" "${folders[@]}" <<'PY'
import csv, json, re, sys
from collections import defaultdict
out, folders = sys.argv[1], sys.argv[2:]
by_e = defaultdict(list)
for folder in folders:
    e = int(re.search(r"-e(\d+)-seed", folder).group(1))
    seed = int(re.search(r"seed(\d+)$", folder).group(1))
    fig = lambda which: json.load(open(f"{folder}/eval/{which}/summary.json"))["figures"]
    u, f = fig("untrained"), fig("final")
    rows = list(csv.DictReader(open(f"{folder}/metrics.csv")))
    half = rows[len(rows) // 2:]
    rate = sum(float(r["env_steps_per_s"]) for r in half) / len(half)
    by_e[e].append(dict(seed=seed, distance=f["mean_distance_m"], speed=f["mean_speed_kmh"],
                        hits=f["hits_per_km"] or 0.0, ratio=f["mean_distance_m"] / max(u["mean_distance_m"], 1e-9),
                        steps=int(rows[-1]["env_steps"]), rate=rate))
lines = ["| E | seed | final distance/run (m) | speed (km/h) | hits/km | x untrained | env steps | env steps/s |",
         "| ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |"]
for e in sorted(by_e):
    for r in sorted(by_e[e], key=lambda r: r["seed"]):
        lines.append(f"| {e} | {r['seed']} | {r['distance']:.1f} | {r['speed']:.1f} | {r['hits']:.2f} | "
                     f"{r['ratio']:.2f} | {r['steps']} | {r['rate']:.0f} |")
lines += ["", "| E | runs | distance/run: mean (worst) | x untrained: mean (worst) | speed: mean (worst) | env steps/s: mean |",
          "| ---: | ---: | ---: | ---: | ---: | ---: |"]
for e in sorted(by_e):
    rs = by_e[e]
    mean = lambda k: sum(r[k] for r in rs) / len(rs)
    worst = lambda k: min(r[k] for r in rs)
    lines.append(f"| {e} | {len(rs)} | {mean('distance'):.1f} ({worst('distance'):.1f}) | "
                 f"{mean('ratio'):.2f} ({worst('ratio'):.2f}) | {mean('speed'):.1f} ({worst('speed'):.1f}) | {mean('rate'):.0f} |")
text = "\n".join(lines)
open(f"{out}/summary.md", "w").write(text + "\n")
print(text)
PY
echo "pictures and summary in $out"
