#!/usr/bin/env bash
# Variants compared at equal env steps over seeds, every run at once (not a CI test). For each
# seed of $SEEDS (0 1 2) and each variant of $VARIANTS (NAME or NAME:FLAGS, FLAGS
# comma-separated: scripts/variants-lib.sh), `rally train --steps STEPS --seed S` with the
# variant's flags; all runs start together, so every variant shares the machine alike and a
# variant that is slower in wall time still gets its STEPS. Then each run's final checkpoint is
# evaluated on every stage with `rally eval --which newest --track all` (EVAL_RUNS 20 runs per
# stage, seed 1), and one table: per run and per variant (mean and worst over the seeds) the
# distance per run, speed and hits per km on the training stages (coast, mountain, snow), the
# distance on the held-out ones (desert, forest), the updates the learner applied and the env
# steps per update; the curves go on one picture per figure. A variant whose flags hold
# --second-host trains on two actor hosts (below).
#
#   scripts/seeds-at-steps.sh STEPS [extra rally train flags for every run...]
#
# RALLY_BIN picks the binary (default target/release/rally, built first). Results in
# runs/<PREFIX, default seeds-at-steps>-<UTC time>/ (summary.md, compare-*.png, one log per
# run); say in the docs what else ran beside it.
set -euo pipefail
cd "$(dirname "$0")/.."
steps="${1:?usage: scripts/seeds-at-steps.sh STEPS [rally train flags...]}"
shift
if [[ -z "${RALLY_BIN:-}" ]]; then
    cargo build --release -p rally
    RALLY_BIN=target/release/rally
fi
stamp="$(date -u +%Y%m%d-%H%M%S)"
out="runs/${PREFIX:-seeds-at-steps}-$stamp"
mkdir -p "$out"
names=()
pids=()
source scripts/variants-lib.sh
companions=()
# A variant with the pseudo-flag --second-host trains on two actor hosts of one worker each:
# rally train's own actor (--workers 1) and a `rally actor` process with its own games, which
# drives the other half of the stage mix (game k of worker 0 is part k of its --track).
start_training() {
    local name="$1" seed="$2" flag
    shift 2
    local flags=() second=0
    for flag in "$@"; do
        if [[ "$flag" == --second-host ]]; then second=1; else flags+=("$flag"); fi
    done
    if [[ $second == 0 ]]; then
        "$RALLY_BIN" train --steps "$steps" --seed "$seed" --name "$name" --no-progress \
            "${flags[@]}" "${extra[@]}" > "$out/$name.log" 2>&1 &
        pids+=($!)
        names+=("$name")
        return
    fi
    local endpoint="tcp/127.0.0.1:$((17400 + ${#names[@]}))"
    "$RALLY_BIN" train --steps "$steps" --seed "$seed" --name "$name" --no-progress \
        --workers 1 --listen "$endpoint" "${flags[@]}" "${extra[@]}" > "$out/$name.log" 2>&1 &
    pids+=($!)
    names+=("$name")
    (
        until grep -q "^bus: learner at" "$out/$name.log" 2> /dev/null; do sleep 1; done
        exec "$RALLY_BIN" actor --run "$name" --connect "$endpoint" --name second-host \
            --workers 1 --local-games --seed "$((seed + 1))" \
            --track snow,generated,coast,mountain "${flags[@]}"
    ) > "$out/$name.second-host.log" 2>&1 &
    companions+=($!)
}
extra=("$@")
for_each_run "$out" start_training
failed=0
for pid in "${pids[@]}"; do
    wait "$pid" || failed=1
done
for pid in "${companions[@]}"; do
    kill "$pid" 2> /dev/null || true
    wait "$pid" 2> /dev/null || true
done
[[ $failed == 0 ]] || { echo "a training run failed: see $out/*.log" >&2; exit 1; }
echo "trained: $(date -u +%H:%M:%S); evaluating"
pids=()
for name in "${names[@]}"; do
    "$RALLY_BIN" eval --checkpoint "runs/$name" --which newest --track all \
        --runs "${EVAL_RUNS:-20}" --seed 1 --out "runs/$name/eval/final" \
        > "$out/$name.eval.log" 2>&1 &
    pids+=($!)
done
for pid in "${pids[@]}"; do
    wait "$pid" || failed=1
done
[[ $failed == 0 ]] || { echo "an evaluation failed: see $out/*.eval.log" >&2; exit 1; }
folders=("${names[@]/#/runs/}")
"$RALLY_BIN" plot "${folders[@]}" --out "$out" > /dev/null
python3 - "$out" "$steps" "${folders[@]}" <<'PY' | tee "$out/summary.md"
import csv, json, os, sys
from collections import defaultdict
from pathlib import Path
out, steps, folders = sys.argv[1], sys.argv[2], [Path(f) for f in sys.argv[3:]]
TRAINING, HELD_OUT = ("coast", "mountain", "snow"), ("desert", "forest")
def figures(run):
    stage = {}
    for summary in (run / "eval" / "final").glob("*/summary.json"):
        stage[summary.parent.name.rsplit("-v", 1)[0]] = json.load(open(summary))["figures"]
    mean = lambda names, key: sum(stage[n][key] for n in names) / len(names)
    hits = [stage[n]["hits_per_km"] for n in TRAINING if stage[n]["hits_per_km"] is not None]
    rows = list(csv.DictReader(open(run / "metrics.csv")))
    env_steps, updates = int(rows[-1]["env_steps"]), int(rows[-1]["version"])
    return dict(distance=mean(TRAINING, "mean_distance_m"), speed=mean(TRAINING, "mean_speed_kmh"),
                hits=sum(hits) / len(hits) if hits else float("nan"),
                held_out=mean(HELD_OUT, "mean_distance_m"), env_steps=env_steps, updates=updates)
by_variant = defaultdict(list)
print(f"# {len(folders)} runs at {steps} env steps each, trained together ({out})\n")
print(f"Training stages (coast, mountain, snow) and held-out ones (desert, forest), {os.environ.get('EVAL_RUNS', 20)} runs each.\n")
print("| run | training m/run | km/h | hits/km | held-out m/run | env steps | updates | env steps/update |")
print("| --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: |")
for run in folders:
    f = figures(run)
    variant = run.name.rsplit("-seed", 1)[0].split("-")[-1]
    by_variant[variant].append(f)
    print(f"| {run.name} | {f['distance']:.1f} | {f['speed']:.1f} | {f['hits']:.2f} | {f['held_out']:.1f} "
          f"| {f['env_steps']} | {f['updates']} | {f['env_steps'] / max(f['updates'], 1):.0f} |")
print("\n| variant | seeds | training m/run mean (worst) | km/h mean | hits/km mean | held-out m/run mean (worst) | updates mean |")
print("| --- | ---: | --- | ---: | ---: | --- | ---: |")
for variant, fs in by_variant.items():
    mean = lambda k: sum(f[k] for f in fs) / len(fs)
    worst = lambda k: min(f[k] for f in fs)
    print(f"| {variant} | {len(fs)} | {mean('distance'):.1f} ({worst('distance'):.1f}) | {mean('speed'):.1f} "
          f"| {mean('hits'):.2f} | {mean('held_out'):.1f} ({worst('held_out'):.1f}) | {mean('updates'):.0f} |")
PY
echo "pictures and summary in $out"
