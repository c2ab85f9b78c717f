#!/usr/bin/env bash
# The Python package's steps of `make test`, with the project's virtual environment:
#   scripts/python-tests.sh install   installs python/ (rally-gym) with its test extras, before
#                                     the Rust tests (one of them trains against a Python game
#                                     server); reinstalls every time (a few seconds), so the
#                                     installed package is the checkout's
#   scripts/python-tests.sh [ARGS]    runs its tests (pytest python/tests ARGS) against the
#                                     debug rally binary (RALLY_BIN; cargo build makes it)
# A machine without the virtual environment, or with RALLY_PYTHON_TESTS=0, skips with one line
# and exits 0; a failing install or test is a failure.
set -euo pipefail
cd "$(dirname "$0")/.."

PY=.venv/bin/python

if [ "${RALLY_PYTHON_TESTS:-1}" = "0" ]; then
    echo "python tests skipped: RALLY_PYTHON_TESTS=0"
    exit 0
fi
if [ ! -x "$PY" ]; then
    echo "python tests skipped: $PY is missing (scripts/setup-torch.sh, run by make setup, creates it)"
    exit 0
fi

if [ "${1:-}" = "install" ]; then
    echo "python-tests: installing ./python[test] (rally-gym) into .venv"
    "$PY" -m pip install --quiet --disable-pip-version-check --progress-bar off "./python[test]"
    "$PY" -c 'import gymnasium, rally_gym, rally_gym.game_pb2'
    echo "python-tests: rally-gym $("$PY" -c 'import rally_gym; print(rally_gym.__version__)') ready"
    exit 0
fi

export RALLY_BIN="${RALLY_BIN:-$PWD/target/debug/rally}"
echo "python-tests: pytest python/tests (RALLY_BIN=$RALLY_BIN)"
exec "$PY" -m pytest python/tests -q -rs "$@"
