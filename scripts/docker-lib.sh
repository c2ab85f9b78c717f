# Sourced by the scripts that need Docker (ci-compose.sh, ci-swarm.sh, swarm-scale.sh).
#
# require_docker NAME: without a Docker engine, fail where CI=true or RALLY_REQUIRE names docker
# (a missing engine there is a failure, not a pass), else say so and exit 0.
require_docker() {
    docker info >/dev/null 2>&1 && return 0
    if [ "${CI:-}" = true ] || [[ ",${RALLY_REQUIRE:-}," == *,docker,* ]]; then
        echo "$1: FAILED: Docker is required (CI=${CI:-}, RALLY_REQUIRE=${RALLY_REQUIRE:-}) but docker info fails" >&2
        exit 1
    fi
    echo "$1: skipped: no Docker engine here (docker info fails)"
    exit 0
}

# ensure_image NAME IMAGE: build IMAGE from target/debug/rally where it is missing (a script run
# alone, not after ci-compose.sh, builds it the way the compose step does).
ensure_image() {
    docker image inspect "$2" >/dev/null 2>&1 && return 0
    echo "$1: no image $2; building it from target/debug/rally"
    RALLY_BINARY=target/debug/rally deploy/build-images.sh "$2"
}
