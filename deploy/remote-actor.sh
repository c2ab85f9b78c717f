#!/usr/bin/env bash
# Runs one actor machine of a rally cluster: N game servers on this host's loopback and an
# actor with N workers that drives them and joins the learner's zenoh bus. Only the learner's
# zenoh port must be reachable from here; the games are never exposed. Ctrl-C or SIGTERM stops
# the actor cleanly, then the games.
set -euo pipefail

usage() {
    cat <<'USAGE'
Usage: deploy/remote-actor.sh --learner HOST[:PORT] [options] [-- more rally actor flags]

  --learner HOST[:PORT]  the learner's zenoh endpoint: HOST:PORT (tcp/, port 7447 by default)
                         or a full zenoh endpoint such as quic/learner.example.org:7447
  --workers N            game servers and workers on this host (default: the number of CPUs)
  --name NAME            this actor's name on the bus (default: the host name)
  --run RUN              run name (default: the config file's, else "default")
  --config FILE          the run's config.toml (the model must match the learner's)
  --zenoh-config FILE    zenoh json5 config (TLS certificates, user/password: docs/deploy.md)
  --first-port PORT      loopback port of the first game server (default 9000)
  --track SPEC           stages the workers drive (a track spec: coast, training, ...;
                         default: the config's [actor] stage, else coast)
  --log-dir DIR          where the game servers' logs go (default: a new folder in /tmp)

The rally binary is $RALLY if set, else `rally` on PATH, else target/release/rally.
Example: deploy/remote-actor.sh --learner 10.0.0.5 --workers 8 --config runs/paper/config.toml
USAGE
}

die() { echo "remote-actor: $*" >&2; exit 1; }

learner="" workers="" name="" run="" config="" zenoh_config=""
first_port=9000 track="" log_dir=""
extra=()
while [ $# -gt 0 ]; do
    case "$1" in
        --learner) learner=${2:?--learner needs a value}; shift 2 ;;
        --workers) workers=${2:?--workers needs a value}; shift 2 ;;
        --name) name=${2:?--name needs a value}; shift 2 ;;
        --run) run=${2:?--run needs a value}; shift 2 ;;
        --config) config=${2:?--config needs a value}; shift 2 ;;
        --zenoh-config) zenoh_config=${2:?--zenoh-config needs a value}; shift 2 ;;
        --first-port) first_port=${2:?--first-port needs a value}; shift 2 ;;
        --track) track=${2:?--track needs a value}; shift 2 ;;
        --log-dir) log_dir=${2:?--log-dir needs a value}; shift 2 ;;
        -h|--help) usage; exit 0 ;;
        --) shift; extra=("$@"); break ;;
        *) usage >&2; die "unknown argument $1" ;;
    esac
done

[ -n "$learner" ] || { usage >&2; die "--learner is required"; }
workers=${workers:-$(nproc)}
[[ "$workers" =~ ^[1-9][0-9]*$ ]] || die "--workers must be a positive number, got $workers"
if ! [[ "$first_port" =~ ^[0-9]+$ ]] || [ "$first_port" -lt 1024 ] || [ $((first_port + workers)) -gt 65536 ]; then
    die "--first-port must leave room for $workers ports between 1024 and 65535, got $first_port"
fi
[ -z "$config" ] || [ -f "$config" ] || die "config file $config does not exist"
[ -z "$zenoh_config" ] || [ -f "$zenoh_config" ] || die "zenoh config file $zenoh_config does not exist"

if [ -n "${RALLY:-}" ]; then
    rally=$RALLY
elif command -v rally >/dev/null; then
    rally=$(command -v rally)
else
    rally=$(dirname "$0")/../target/release/rally
fi
[ -x "$rally" ] || die "no rally binary at $rally (set RALLY, put rally on PATH, or make build)"

# HOST[:PORT] means plain TCP; anything with a '/' is already a zenoh endpoint.
if [[ "$learner" == */* ]]; then
    endpoint=$learner
    address=${learner#*/}
else
    [[ "$learner" == *:* ]] || learner="$learner:7447"
    endpoint="tcp/$learner"
    address=$learner
fi
host=${address%:*} port=${address##*:}
host=${host#[} host=${host%]}
# Only a TCP endpoint can be probed from bash; QUIC (and UDP) run over UDP, where nothing
# answers a probe: the actor itself says when it cannot join (rally actor's endpoint errors).
case "$endpoint" in
    tcp/*)
        timeout 5 bash -c "exec 3<>/dev/tcp/$host/$port" 2>/dev/null ||
            die "cannot reach the learner at $host:$port (is it running with --listen tcp/0.0.0.0:$port, is the port open?)"
        ;;
    *) echo "remote-actor: not probing $endpoint (only tcp/ endpoints can be probed); the actor reports if it cannot join" ;;
esac

port_answers() { timeout 1 bash -c "exec 3<>/dev/tcp/127.0.0.1/$1" 2>/dev/null; }
for ((i = 0; i < workers; i++)); do
    ! port_answers $((first_port + i)) || die "loopback port $((first_port + i)) is taken; choose --first-port"
done

log_dir=${log_dir:-$(mktemp -d /tmp/rally-games.XXXXXX)}
mkdir -p "$log_dir"
pids=()
# shellcheck disable=SC2317 # called by the trap
cleanup() {
    trap - EXIT INT TERM
    if [ -n "${actor_pid:-}" ] && kill -TERM "$actor_pid" 2>/dev/null; then
        wait "$actor_pid" || true
    fi
    for pid in "${pids[@]}"; do kill -TERM "$pid" 2>/dev/null || true; done
    wait 2>/dev/null || true
}
trap cleanup EXIT INT TERM

games=()
for ((i = 0; i < workers; i++)); do
    addr=127.0.0.1:$((first_port + i))
    # Each session names its stage (the actor's track spec), so the server's own default
    # stage only matters to clients that name none.
    "$rally" game --listen "$addr" >"$log_dir/game-$i.log" 2>&1 &
    pids+=($!)
    games+=(--game "$addr")
done
for ((i = 0; i < workers; i++)); do
    for _ in $(seq 50); do
        port_answers $((first_port + i)) && break
        kill -0 "${pids[$i]}" 2>/dev/null || die "game server $i exited: $(tail -n 5 "$log_dir/game-$i.log")"
        sleep 0.1
    done
    port_answers $((first_port + i)) || die "game server $i does not answer on port $((first_port + i))"
done
echo "remote-actor: $workers game servers on 127.0.0.1:$first_port.. (logs in $log_dir); actor -> $endpoint"

args=(actor --connect "$endpoint" --workers "$workers" --name "${name:-$(hostname)}")
# Without --track the config's [actor] stage decides (coast without a config).
[ -z "$track" ] || args+=(--track "$track")
[ -z "$run" ] || args+=(--run "$run")
[ -z "$config" ] || args+=(--config "$config")
[ -z "$zenoh_config" ] || args+=(--zenoh-config "$zenoh_config")
"$rally" "${args[@]}" "${games[@]}" "${extra[@]}" &
actor_pid=$!
# Waiting in the background lets the trap forward Ctrl-C/SIGTERM to the actor.
set +e
wait "$actor_pid"
status=$?
actor_pid=""
exit "$status"
