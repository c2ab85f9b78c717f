#!/usr/bin/env bash
# The Swarm scale test (issue 36; figures in docs/scaling.md): deploys deploy/stack.yml on a
# single-node swarm (initialised here, and left, when the engine is in none) with one actor
# replica of one worker, `docker service scale`s the actors to REPLICAS (default 6), waits
# until the learner's status lists every replica alive with gradients applied from each, then
# scales them to 0 and checks, for every replica, that the learner heard every gradients
# message the replica says it sent ("actor stopped: ... N gradients sent" in its log) with
# no sequence number missing. The learner, its volume and the stack are removed at the end.
#
# Usage: scripts/swarm-scale.sh [REPLICAS]
# Environment: RALLY_IMAGE (default rally:latest; built from target/debug/rally when missing).
# Without a Docker engine: a failure where RALLY_REQUIRE names docker (or in CI), else a skip.
set -euo pipefail
cd "$(dirname "$0")/.."
replicas=${1:-6}
say() { echo "swarm-scale: $*"; }
source scripts/docker-lib.sh
require_docker swarm-scale
image=${RALLY_IMAGE:-rally:latest}
ensure_image swarm-scale "$image"

stack=rallyscale$$
work=$(mktemp -d)
initialised=no
labelled=no
node=
logs_pid=
cleanup() {
    [ -n "$logs_pid" ] && kill "$logs_pid" 2>/dev/null || true
    docker stack rm "$stack" >/dev/null 2>&1 || true
    for _ in $(seq 120); do
        [ -z "$(docker ps -aq --filter "label=com.docker.stack.namespace=$stack")" ] &&
            [ -z "$(docker network ls -q --filter "label=com.docker.stack.namespace=$stack")" ] && break
        sleep 1
    done
    docker volume rm "${stack}_run" "${stack}_evaluation" >/dev/null 2>&1 || true
    if [ "$initialised" = yes ]; then
        docker swarm leave --force >/dev/null 2>&1 || true
    elif [ "$labelled" = yes ]; then
        docker node update --label-rm rally.learner "$node" >/dev/null 2>&1 || true
    fi
    rm -rf "$work"
}
trap cleanup EXIT

case "$(docker info --format '{{.Swarm.LocalNodeState}}')" in
    inactive) docker swarm init --advertise-addr 127.0.0.1 >/dev/null; initialised=yes ;;
    active) ;;
    *) say "FAILED: the engine's swarm is neither inactive nor active" >&2; exit 1 ;;
esac
node=$(docker info --format '{{.Swarm.NodeID}}')
if [ "$(docker node inspect self --format '{{index .Spec.Labels "rally.learner"}}')" != true ]; then
    docker node update --label-add rally.learner=true "$node" >/dev/null
    labelled=yes
fi
deploy/swarm-secrets.sh "$work/secrets" >/dev/null
started=$(date +%s)
RALLY_SECRETS=$work/secrets RALLY_IMAGE=$image RALLY_ACTORS=1 RALLY_ACTOR_WORKERS=1 \
    RALLY_BUS_PORT=0 docker stack deploy -c deploy/stack.yml "$stack" >/dev/null

# The learner's status, read inside its container with its credentials.
status() {
    local container
    container=$(docker ps -q --filter "label=com.docker.swarm.service.name=${stack}_learner" | head -n 1)
    [ -n "$container" ] || return 0
    docker exec "$container" rally monitor --config=/etc/rally/run.toml \
        --connect=quic/localhost:7447 --zenoh-config=/run/secrets/zenoh-learner.json5 \
        --json --once --timeout-s=10 2>/dev/null | grep '^{' | tail -n 1 || true
}
cat >"$work/check.py" <<'PY'
import json, re, sys
mode, n = sys.argv[1], int(sys.argv[2])
try:
    s = json.loads(sys.stdin.read() or "null") or {}
except ValueError:
    s = {}
def per_actor(field):
    out = {}
    for worker, v in (s.get(field) or {}).items():
        out.setdefault(worker.split("/")[0], []).append(v)
    return out
applied = {a: sum(v) for a, v in per_actor("applied_by_worker").items()}
names = [f"actor-{k}" for k in range(1, n + 1)]
if mode == "trained":
    ok = sorted(s.get("actors_alive", [])) == sorted(names) and all(applied.get(a, 0) > 0 for a in names)
    print(f"alive {len(s.get('actors_alive', []))}, applied {[applied.get(a, 0) for a in names]}, "
          f"{s.get('updates_per_s', 0):.1f} updates/s, {s.get('env_steps_per_s', 0):.0f} env steps/s, "
          f"dropped {s.get('dropped', {})}")
    sys.exit(0 if ok else 1)
if mode == "gone":
    sys.exit(0 if not s.get("actors_alive") and s else 1)
# mode "lost": the replicas' own counts (lines "<task> | ... actor stopped: ... N gradients sent")
sent = {}
for line in open(sys.argv[3], errors="replace"):
    m = re.search(r"actor stopped:.* (\d+) gradients sent", line)
    t = re.match(r"\S+_actor\.(\d+)\.", line)
    if m and t:
        sent[f"actor-{t.group(1)}"] = int(m.group(1))
seq = per_actor("sequences_by_worker")
bad = []
for a in names:
    last = sum(w.get("last", 0) for w in seq.get(a, []))
    missing = sum(w.get("missing", 0) for w in seq.get(a, []))
    print(f"{a}: {sent.get(a)} sent, {applied.get(a, 0)} applied, heard up to {last}, {missing} missing")
    if a not in sent or last != sent[a] or missing != 0 or applied.get(a, 0) == 0:
        bad.append(a)
print(f"dropped {s.get('dropped', {})}, gradients_missing {s.get('gradients_missing')}")
sys.exit(1 if bad else 0)
PY
# wait_for WHAT SECONDS MODE [ARGS]: until the checker passes on a status.
wait_for() {
    local what=$1 limit=$2 mode=$3 deadline=$(($(date +%s) + $2))
    shift 3
    while [ "$(date +%s)" -lt "$deadline" ]; do
        if status | python3 "$work/check.py" "$mode" "$replicas" "$@" >"$work/last" 2>&1; then
            cat "$work/last"
            return 0
        fi
        sleep 2
    done
    say "FAILED: no $what within $limit s; last: $(cat "$work/last")" >&2
    exit 1
}

replicas_saved=$replicas
replicas=1
wait_for "actor-1 training" 300 trained
say "1 replica training after $(($(date +%s) - started)) s"
replicas=$replicas_saved
scaled=$(date +%s)
docker service scale --detach "${stack}_actor=$replicas" >/dev/null
wait_for "$replicas replicas training" $((60 * replicas)) trained
say "$replicas replicas alive with gradients applied from each $(($(date +%s) - scaled)) s after the scale"
docker service logs --follow "${stack}_actor" >"$work/actors.log" 2>&1 &
logs_pid=$!
sleep 20   # train a while at full size
status | python3 "$work/check.py" trained "$replicas" || true
scaled=$(date +%s)
docker service scale --detach "${stack}_actor=0" >/dev/null
wait_for "every replica gone" 120 gone
sleep 5   # the last logs
wait_for "every replica's gradients heard" 30 lost "$work/actors.log"
say "PASSED: $replicas replicas, every gradient sent applied or counted, none missing; scale to 0 took $(($(date +%s) - scaled)) s; whole test $(($(date +%s) - started)) s"
