#!/usr/bin/env bash
# CI's docker compose check (issue 7), after `make test`: builds the image from the debug binary
# the tests ran, brings deploy/docker-compose.yml up, waits for gradients from both actor
# containers, takes it down. Without a Docker engine it fails in CI (CI=true, or RALLY_REQUIRE
# naming docker) and elsewhere says so and does nothing. Installs what
# the image build needs (patchelf; debootstrap for the base image where no registry answers).
set -euo pipefail
cd "$(dirname "$0")/.."
source scripts/docker-lib.sh
require_docker ci-compose
missing=()
command -v patchelf >/dev/null || missing+=(patchelf)
if ! docker image inspect debian:bookworm-slim >/dev/null 2>&1 && ! command -v debootstrap >/dev/null; then
    missing+=(debootstrap)
fi
if ((${#missing[@]})); then
    echo "ci-compose: installing ${missing[*]}"
    apt-get update -qq && apt-get install -y -qq "${missing[@]}" >/dev/null
fi
if ! docker image inspect debian:bookworm-slim >/dev/null 2>&1; then
    docker pull debian:bookworm-slim 2>/dev/null || deploy/make-base-image.sh
fi
RALLY_BINARY=target/debug/rally cargo nextest run --workspace --run-ignored ignored-only -E 'test(compose)'
