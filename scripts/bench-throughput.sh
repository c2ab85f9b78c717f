#!/usr/bin/env bash
# The throughput benchmark (not a CI test), in one run on one machine:
#  1. the batched compute limit, `rally bench compute --batch E` for E in $BATCHES: what acting
#     for E games in one forward pass and the update over their E rollouts cost one core per
#     env step (decision);
#  2. `rally train` end to end for each entry of $ENVS, MINUTES each: E (--envs-per-worker), or
#     E/client for the action repeat on the client (one Step per frame, every frame rendered:
#     the stepping before Step.repeat); decisions/s, game frames/s, the share of that E's
#     compute limit reached, gradients received and applied per second, bytes per update,
#     staleness, and the ratio to the first entry.
#
#   scripts/bench-throughput.sh [MINUTES] [extra rally train flags, e.g. --encoder paper]
#
# RALLY_BIN picks the binary (default: target/release/rally, built first). ENCODER (mnih) is
# passed to both; T_MAX (20, rally train's default) to the compute limit; BATCHES (1 4 8 16 32)
# and ENVS (1/client 1 4 8) choose the sizes. Say in the docs what else ran on the machine.
set -euo pipefail
cd "$(dirname "$0")/.."
minutes="${1:-3}"
shift || true
if [[ -z "${RALLY_BIN:-}" ]]; then
    cargo build --release -p rally
    RALLY_BIN=target/release/rally
fi
encoder="${ENCODER:-mnih}"
batches="${BATCHES:-1 4 8 16 32}"
envs="${ENVS:-1/client 1 4 8}"
stamp="$(date -u +%Y%m%d-%H%M%S)"
tmp=$(mktemp -d)
trap 'rm -rf "$tmp"' EXIT
limits="$tmp/limits"
for batch in $batches; do
    line=$("$RALLY_BIN" bench compute --encoder "$encoder" --t-max "${T_MAX:-20}" --batch "$batch")
    echo "$line"
    per_core=$(sed -n 's/^= \([0-9.]*\) env steps\/s per core.*/\1/p' <<< "$line")
    echo "$batch $per_core" >> "$limits"
done
runs=()
for entry in $envs; do
    e="${entry%/client}"
    repeat_on=game
    [[ "$entry" == */client ]] && repeat_on=client
    name="bench-throughput-$stamp-e$e-$repeat_on"
    "$RALLY_BIN" train --track coast --minutes "$minutes" --name "$name" --no-progress \
        --encoder "$encoder" --envs-per-worker "$e" --repeat-on "$repeat_on" "$@" \
        > "$tmp/$name.out" 2>&1 \
        || { cat "$tmp/$name.out"; exit 1; }
    grep -E '^(bus:|stopped|last status)' "$tmp/$name.out" || true
    runs+=("$entry:runs/$name")
done
python3 - "$limits" "$(nproc)" "${runs[@]}" <<'PY'
import csv, sys, tomllib
limits_path, cores, runs = sys.argv[1], int(sys.argv[2]), sys.argv[3:]
limits = {int(b): float(v) for b, v in (l.split() for l in open(limits_path) if l.strip())}
print(f"\nbatched compute limit (env steps/s per core, x {cores} cores):")
for b, v in sorted(limits.items()):
    print(f"  E={b:>2}: {v:7.1f} per core, {v * cores:7.1f} on {cores} cores")
print("\nend to end (second half of each run):")
print("  E        | decisions/s | frames/s | share of E's limit | grads recv/s | applied/s | kB/update | staleness")
base = None
for run in runs:
    entry, folder = run.split(":", 1)
    e = int(entry.split("/")[0])
    config = tomllib.load(open(f"{folder}/config.toml", "rb"))
    repeat = config["actor"]["action_repeat"]
    rows = list(csv.DictReader(open(f"{folder}/metrics.csv")))
    half = rows[len(rows) // 2:]
    mean = lambda key: sum(float(r[key]) for r in half) / len(half)
    dt = float(half[-1]["uptime_s"]) - float(half[0]["uptime_s"])
    rate = lambda key: (float(half[-1][key]) - float(half[0][key])) / dt if dt > 0 else 0.0
    decisions = mean("env_steps_per_s")
    limit = limits.get(e)
    share = f"{decisions / (limit * cores):.2f}" if limit else "n/a (no --batch run)"
    base = base or decisions
    print(f"  {entry:<8} | {decisions:11.1f} | {decisions * repeat:8.1f} | {share:>18} | "
          f"{rate('gradients_received'):12.1f} | {rate('updates_applied'):9.1f} | "
          f"{mean('bytes_per_update') / 1e3:9.1f} | {mean('mean_staleness'):9.2f}"
          f"   ({decisions / base:.2f}x {runs[0].split(':')[0]})")
PY
