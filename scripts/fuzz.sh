#!/usr/bin/env bash
# The long fuzz run (not a CI test): the property tests of the game bridge's frame and message
# decoding (game-bridge/tests/fuzz.rs) and of the bus decoders (agent/tests/codec_fuzz.rs), with
# PROPTEST_CASES cases per property instead of the test suite's 256. Prints each property's
# count and the total time; a failure prints the shrunk input that broke it.
#
#   scripts/fuzz.sh [CASES]          # default 20000 cases per property
#
# PROPTEST_MAX_SHRINK_ITERS and the other PROPTEST_* variables work as proptest documents.
# Extra packages can be named in FUZZ_PACKAGES (as -p flags) to reuse a build made with them.
set -euo pipefail
cd "$(dirname "$0")/.."
cases="${1:-${PROPTEST_CASES:-20000}}"
packages=(-p rally-game-bridge -p rally-agent ${FUZZ_PACKAGES:-})
filter='binary(fuzz) | binary(codec_fuzz)'
# Build first, so that the time printed is the fuzzing alone.
cargo nextest run "${packages[@]}" -E "$filter" --no-run
start=$(date +%s)
status=0
PROPTEST_CASES="$cases" cargo nextest run "${packages[@]}" -E "$filter" --no-capture \
    --no-fail-fast || status=$?
end=$(date +%s)
echo "fuzz.sh: PROPTEST_CASES=$cases per property, $((end - start)) s, exit $status"
exit "$status"
