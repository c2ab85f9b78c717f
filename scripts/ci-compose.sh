#!/usr/bin/env bash
# CI's docker compose check (issue 7), after `make test`: builds the image from the debug binary
# the tests ran, brings deploy/docker-compose.yml up, waits for gradients from both actor
# containers, takes it down. Without a Docker engine it fails in CI (CI=true, or RALLY_REQUIRE
# naming docker) and elsewhere says so and does nothing. Installs what
# the image build needs (patchelf; debootstrap for the base image where no registry answers).
set -euo pipefail
cd "$(dirname "$0")/.."
if ! docker info >/dev/null 2>&1; then
    # In CI (or wherever RALLY_REQUIRE names docker) a missing engine is a failure, not a pass.
    if [ "${CI:-}" = true ] || [[ ",${RALLY_REQUIRE:-}," == *,docker,* ]]; then
        echo "ci-compose: FAILED: Docker is required (CI=${CI:-}, RALLY_REQUIRE=${RALLY_REQUIRE:-}) but docker info fails" >&2
        exit 1
    fi
    echo "ci-compose: skipped: no Docker engine here (docker info fails)"
    exit 0
fi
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
