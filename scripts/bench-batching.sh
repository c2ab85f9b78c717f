#!/usr/bin/env bash
# Learning per wall-clock with batched actors (not a CI test): scripts/bench-seeds.sh with one
# variant per games-per-worker E of $ENVS (1 4): the seeds of $SEEDS (0 1 2) for each, MINUTES
# (default 30) each, then the mean and the worst over the seeds per E, and the curves.
#
#   scripts/bench-batching.sh [MINUTES] [extra rally train flags...]
#
# Results in runs/bench-batching-<UTC time>/ (summary.md, compare-*.png).
set -euo pipefail
cd "$(dirname "$0")/.."
variants=()
for e in ${ENVS:-1 4}; do
    variants+=("e$e:--envs-per-worker=$e")
done
PREFIX=bench-batching VARIANTS="${variants[*]}" exec scripts/bench-seeds.sh "$@"
