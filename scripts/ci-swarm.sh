#!/usr/bin/env bash
# CI's Docker Swarm check (issue 18), after scripts/ci-compose.sh: deploys deploy/stack.yml on a
# single-node swarm (initialised by the test, and left, when the engine is in none), scales the
# actors 1 -> 3 -> 1 and checks the learner's status after each step. It reuses the image the
# compose step built from the same debug binary, so CI builds it once. Without a Docker engine
# it fails in CI (CI=true, or RALLY_REQUIRE naming docker) and elsewhere says so and does nothing.
set -euo pipefail
cd "$(dirname "$0")/.."
source scripts/docker-lib.sh
require_docker ci-swarm
image=${RALLY_IMAGE:-rally:latest}
ensure_image ci-swarm "$image"
# A test killed before its clean-up (a CI timeout) leaves its stack behind: remove those first.
if [ "$(docker info --format '{{.Swarm.LocalNodeState}}')" = active ]; then
    for stack in $(docker stack ls --format '{{.Name}}' 2>/dev/null | grep '^rallytest' || true); do
        echo "ci-swarm: removing the stack $stack an earlier run left"
        docker stack rm "$stack"
    done
fi
started=$(date +%s)
RALLY_IMAGE=$image cargo nextest run --workspace --run-ignored ignored-only -E 'binary(swarm)'
echo "ci-swarm: took $(($(date +%s) - started)) s"
