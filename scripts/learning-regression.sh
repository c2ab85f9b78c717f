#!/usr/bin/env bash
# The learning regression check, run by hand (not CI: it trains for real and takes most of an
# few hours on 2 cores): `rally train --track coast` with the defaults for a fixed budget of
# environment steps on seeds 0, 1 and 2, then `rally eval` of each final checkpoint and of the
# untrained network (same architecture, fresh weights) over the same evaluation runs. Passes
# when every seed's mean distance per run is at least RATIO times the untrained network's.
# A fixed step budget, not minutes: the check does not depend on how fast the machine is.
#
#   scripts/learning-regression.sh [STEPS] [extra rally train flags...]
#
# STEPS defaults to 800000 and RATIO to 3.0: docs/experiments.md measured 3.37x on coast after
# 800 k steps (one seed); the bar leaves room for the spread between seeds (docs/reliability.md). RALLY_BIN picks the binary (default: target/release/rally,
# built first); EVAL_RUNS (20) and EVAL_MAX_STEPS (3000) size each evaluation; SEEDS ("0 1 2")
# the seeds. Run folders: runs/regress-<UTC time>-seed<N>/. Exit status 1 on a regression.
set -euo pipefail
cd "$(dirname "$0")/.."
steps="${1:-800000}"
shift || true
if [[ -z "${RALLY_BIN:-}" ]]; then
    cargo build --release -p rally
    RALLY_BIN=target/release/rally
fi
ratio="${RATIO:-3.0}"
runs="${EVAL_RUNS:-20}"
max_steps="${EVAL_MAX_STEPS:-3000}"
stamp="$(date -u +%Y%m%d-%H%M%S)"
folders=()
for seed in ${SEEDS:-0 1 2}; do
    name="regress-$stamp-seed$seed"
    run="runs/$name"
    "$RALLY_BIN" train --track coast --steps "$steps" --seed "$seed" --name "$name" \
        --no-progress "$@"
    for which in untrained final; do
        flag=()
        [[ "$which" == untrained ]] && flag=(--untrained)
        "$RALLY_BIN" eval --checkpoint "$run" --which newest --track coast --runs "$runs" --respawn random \
            --max-frames "$max_steps" --seed 1 --out "$run/eval/$which" "${flag[@]}"
    done
    folders+=("$run")
done

python3 - "$ratio" "$steps" "${folders[@]}" <<'PY'
import json, sys
bar, steps, runs = float(sys.argv[1]), sys.argv[2], sys.argv[3:]
failed = []
for run in runs:
    fig = lambda which: json.load(open(f"{run}/eval/{which}/summary.json"))["figures"]
    u, f = fig("untrained"), fig("final")
    ratio = f["mean_distance_m"] / u["mean_distance_m"] if u["mean_distance_m"] > 0 else float("inf")
    verdict = "PASS" if ratio >= bar else "FAIL"
    print(f"{run}: {f['mean_distance_m']:.1f} m/run against {u['mean_distance_m']:.1f} m untrained: "
          f"{ratio:.2f}x (bar {bar}x, {steps} env steps): {verdict}")
    if ratio < bar:
        failed.append(run)
print(f"learning regression check: {len(runs) - len(failed)} of {len(runs)} seeds pass")
sys.exit(1 if failed else 0)
PY
