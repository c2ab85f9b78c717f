#!/usr/bin/env bash
# The multi-seed learning benchmark (not a CI test). For each variant of $VARIANTS and each seed
# of $SEEDS (0 1 2), scripts/bench-learning.sh MINUTES (default 30) with --seed S and the
# variant's flags, one run after another on this machine; then one table: per run and per
# variant (mean and worst over the seeds) the final evaluation (distance per run, speed, hits per
# km, the ratio to the untrained network's distance), the training rate, the collapse figures
# (after the first quarter of the budget, the lowest rolling training distance as a share of its
# best so far, over the last 50, 100 and 200 runs; issue 12's rule, never below 0.5, judged on
# the 100-run window) and the share of the last quarter's training runs that ended stuck
# (scripts/seeds-summary.py, which also summarises any set of such run folders afterwards).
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
source scripts/variants-lib.sh
# Seed by seed, every variant in turn: a machine whose speed drifts over the hour then slows
# every variant alike.
train_and_evaluate() {
    local name="$1" seed="$2"
    shift 2
    NAME="$name" scripts/bench-learning.sh "$minutes" --seed "$seed" "$@" "${extra[@]}" \
        2> "$out/$name.log" | tee "$out/$name.txt" | grep -E 'untrained:|final:|ratio|training:'
    folders+=("runs/$name")
}
extra=("$@")
for_each_run "$out" train_and_evaluate
"$RALLY_BIN" plot "${folders[@]}" --out "$out" > /dev/null
scripts/seeds-summary.py "$minutes" "$out" "${folders[@]}"
echo "pictures and summary in $out"
