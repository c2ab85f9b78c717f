#!/usr/bin/env bash
# Makes the project-local virtual environment with the PyTorch that tch 0.24 is built for, only
# when it is missing, and points .venv/libtorch at its torch package so that cargo finds libtorch.
set -euo pipefail
cd "$(dirname "$0")/.."

TORCH_VERSION=2.11.0
VENV=.venv
PY=$VENV/bin/python

if [ ! -x "$PY" ]; then
    echo "setup: creating virtual environment $VENV"
    python3 -m venv "$VENV"
fi

have=$("$PY" -c 'import torch; print(torch.__version__.split("+")[0])' 2>/dev/null || true)
if [ "$have" != "$TORCH_VERSION" ]; then
    echo "setup: installing torch==$TORCH_VERSION into $VENV (about 3 GB with its CUDA libraries; a few minutes)"
    "$PY" -m pip install --quiet --disable-pip-version-check --progress-bar off \
        "torch==$TORCH_VERSION" numpy safetensors
fi
"$PY" -c 'import numpy, safetensors' 2>/dev/null || \
    "$PY" -m pip install --quiet --disable-pip-version-check --progress-bar off numpy safetensors

torch_dir=$("$PY" -c 'import os, torch; print(os.path.dirname(torch.__file__))')
ln -sfn "$torch_dir" "$VENV/libtorch"

# cargo-nextest runs the test suite; install it once if this machine lacks it.
if ! cargo nextest --version >/dev/null 2>&1; then
    echo "setup: installing cargo-nextest"
    cargo install --locked cargo-nextest
fi
echo "setup: torch $TORCH_VERSION ready at $torch_dir"
