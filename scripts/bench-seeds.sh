#!/usr/bin/env bash
# The multi-seed learning benchmark (not a CI test). For each variant of $VARIANTS and each seed
# of $SEEDS (0 1 2), scripts/bench-learning.sh MINUTES (default 30) with --seed S and the
# variant's flags, one run after another on this machine; then one table: per run and per
# variant (mean and worst over the seeds) the final evaluation (distance per run, speed, hits per
# km, the ratio to the untrained network's distance), the training rate, and the collapse
# figure: after the first quarter of the budget, the lowest training distance (mean of the
# learner's last 50 runs) as a share of its best so far (issue 12's rule: never below 0.5).
# The curves of every run go on one picture per figure (`rally plot RUN RUN ... --out`).
#
#   scripts/bench-seeds.sh [MINUTES] [extra rally train flags for every run...]
#
# VARIANTS is a space-separated list of NAME or NAME:FLAGS (NAME without dashes), FLAGS
# comma-separated, e.g.
# "defaults e1:--envs-per-worker=1 plain:--config=plain.toml" (default: "defaults", no flags).
# RALLY_BIN, EVAL_RUNS and EVAL_MAX_STEPS as in bench-learning.sh. Results in
# runs/bench-seeds-<UTC time>/ (summary.md, compare-*.png, one log per run); say in the docs
# what else ran beside it.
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
out="runs/${PREFIX:-bench-seeds}-$stamp"
mkdir -p "$out"
folders=()
# Seed by seed, every variant in turn: a machine whose speed drifts over the hour then slows
# every variant alike.
for seed in ${SEEDS:-0 1 2}; do
    for variant in ${VARIANTS:-defaults}; do
        vname="${variant%%:*}"
        flags=()
        if [[ "$variant" == *:* ]]; then
            IFS=',' read -r -a flags <<< "${variant#*:}"
        fi
        name="$(basename "$out")-$vname-seed$seed"
        echo "== $vname seed $seed: $name (${flags[*]:-no flags})"
        NAME="$name" scripts/bench-learning.sh "$minutes" --seed "$seed" "${flags[@]}" "$@" \
            2> "$out/$name.log" | tee "$out/$name.txt" | grep -E 'untrained:|final:|ratio|training:'
        folders+=("runs/$name")
    done
done
"$RALLY_BIN" plot "${folders[@]}" --out "$out" > /dev/null
python3 - "$out" "$minutes" "${folders[@]}" <<'PY'
import csv, json, re, sys
from collections import defaultdict
out, minutes, folders = sys.argv[1], float(sys.argv[2]), sys.argv[3:]

def worst_share(rows):
    """After the first quarter of the budget, min over rows of distance / best distance so far."""
    best, worst = 0.0, None
    for r in rows:
        if int(r["runs_total"]) == 0:
            continue
        d = float(r["mean_distance_m"])
        best = max(best, d)
        if float(r["uptime_s"]) >= minutes * 60 / 4 and best > 0:
            worst = d / best if worst is None else min(worst, d / best)
    return worst

by_variant = defaultdict(list)
for folder in folders:
    variant, seed = re.search(r"-([^-]+)-seed(\d+)$", folder).groups()
    fig = lambda which: json.load(open(f"{folder}/eval/{which}/summary.json"))["figures"]
    u, f = fig("untrained"), fig("final")
    rows = list(csv.DictReader(open(f"{folder}/metrics.csv")))
    half = rows[len(rows) // 2:]
    rate = sum(float(r["env_steps_per_s"]) for r in half) / max(len(half), 1)
    by_variant[variant].append(dict(
        seed=int(seed), distance=f["mean_distance_m"], speed=f["mean_speed_kmh"],
        hits=f["hits_per_km"] or 0.0, untrained=u["mean_distance_m"],
        ratio=f["mean_distance_m"] / max(u["mean_distance_m"], 1e-9),
        steps=int(rows[-1]["env_steps"]), rate=rate, share=worst_share(rows)))

fmt_share = lambda s: "n/a" if s is None else f"{s:.2f}"
lines = ["| variant | seed | final distance/run (m) | speed (km/h) | hits/km | x untrained | "
         "lowest/best training distance after 1/4 | env steps | env steps/s |",
         "| --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |"]
for v, rs in by_variant.items():
    for r in sorted(rs, key=lambda r: r["seed"]):
        lines.append(f"| {v} | {r['seed']} | {r['distance']:.1f} | {r['speed']:.1f} | {r['hits']:.2f} | "
                     f"{r['ratio']:.2f} | {fmt_share(r['share'])} | {r['steps']} | {r['rate']:.0f} |")
lines += ["", "| variant | seeds | distance/run: mean (worst) | x untrained: mean (worst) | "
          "speed: mean (worst) | lowest/best: worst | env steps/s: mean |",
          "| --- | ---: | ---: | ---: | ---: | ---: | ---: |"]
for v, rs in by_variant.items():
    mean = lambda k: sum(r[k] for r in rs) / len(rs)
    worst = lambda k: min(r[k] for r in rs)
    shares = [r["share"] for r in rs if r["share"] is not None]
    lines.append(f"| {v} | {len(rs)} | {mean('distance'):.1f} ({worst('distance'):.1f}) | "
                 f"{mean('ratio'):.2f} ({worst('ratio'):.2f}) | {mean('speed'):.1f} ({worst('speed'):.1f}) | "
                 f"{fmt_share(min(shares) if shares else None)} | {mean('rate'):.0f} |")
text = "\n".join(lines)
open(f"{out}/summary.md", "w").write(text + "\n")
print(text)
PY
echo "pictures and summary in $out"
