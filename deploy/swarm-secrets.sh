#!/usr/bin/env bash
# Makes the files that deploy/stack.yml turns into Docker secrets: a CA, the learner's TLS
# certificate and key, one password per role, the learner's user dictionary and one zenoh config
# per role (deploy/zenoh-acl.json5 with its role's user and password, and the secrets' paths).
#
# Usage: deploy/swarm-secrets.sh DIR [NAME...]
#   DIR   the folder to fill (made mode 700); when it already holds a CA, nothing is made
#         again, so a redeploy keeps its credentials. monitor-outside.json5 there is the
#         monitor's config for tools on a machine outside the swarm (paths into DIR).
#   NAME  more names (DNS names or IPs) the learner's certificate holds, for monitors that reach
#         the learner's published port from outside the swarm (e.g. the learner node's name).
#         The certificate always holds `learner` (the service name actors connect to),
#         `localhost` and 127.0.0.1 (the health checks inside the learner's container).
#
# Then: RALLY_SECRETS=DIR docker stack deploy -c deploy/stack.yml rally (docs/deploy.md).
# ca-key.pem stays in DIR and is never given to the swarm: keep it, or delete it once the
# learner's certificate is made.
set -euo pipefail

die() { echo "swarm-secrets: $*" >&2; exit 1; }

[ $# -ge 1 ] || die "usage: deploy/swarm-secrets.sh DIR [NAME...]"
dir=$1
shift
template=$(dirname "$0")/zenoh-acl.json5
[ -f "$template" ] || die "$template is missing"
command -v openssl >/dev/null || die "openssl is missing; install it with: apt-get install openssl"

if [ -f "$dir/ca.pem" ]; then
    echo "swarm-secrets: $dir already holds a CA; keeping its files"
    exit 0
fi
mkdir -p "$dir"
chmod 700 "$dir"
dir=$(cd "$dir" && pwd)
# Private keys and passwords: readable by their owner only.
umask 077

san="subjectAltName=DNS:learner,DNS:localhost,IP:127.0.0.1"
for name in "$@"; do
    if [[ "$name" =~ ^[0-9.]+$ || "$name" == *:* ]]; then
        san+=",IP:$name"
    else
        san+=",DNS:$name"
    fi
done
# openssl prints its progress on stderr; keep it for when it fails.
log=$dir/openssl.log
ssl() { openssl "$@" 2>>"$log" || die "openssl $1 failed: $(tail -n 5 "$log")"; }
ssl req -x509 -newkey rsa:2048 -nodes -days 365 -subj /CN=rally-swarm-ca \
    -keyout "$dir/ca-key.pem" -out "$dir/ca.pem"
ssl req -newkey rsa:2048 -nodes -subj /CN=learner \
    -keyout "$dir/learner-key.pem" -out "$dir/learner.csr"
ssl x509 -req -in "$dir/learner.csr" -CA "$dir/ca.pem" -CAkey "$dir/ca-key.pem" \
    -CAcreateserial -days 365 -extfile <(echo "$san") -out "$dir/learner.pem"
rm -f "$dir/learner.csr" "$dir/ca.srl" "$log"

# The learner's dictionary holds every role; each role's config holds its own password only.
: >"$dir/zenoh-users.txt"
for role in learner actor monitor; do
    password=$(openssl rand -hex 24)
    echo "$role:$password" >>"$dir/zenoh-users.txt"
    out=$dir/zenoh-$role.json5
    sed -e "s|/etc/rally/tls/|/run/secrets/|" \
        -e "s|/etc/rally/zenoh-users.txt|/run/secrets/zenoh-users.txt|" \
        -e "s|user: \"learner\"|user: \"$role\"|" \
        -e "s|password: \"CHANGE-ME\"|password: \"$password\"|" \
        "$template" >"$out"
    # Only the learner listens and checks credentials: the others get neither the learner's
    # key nor the dictionary (which holds the learner's password).
    if [ "$role" != learner ]; then
        sed -i -e '/listen_private_key\|listen_certificate\|dictionary_file/d' "$out"
    fi
    grep -q "user: \"$role\"" "$out" && grep -q "password: \"$password\"" "$out" ||
        die "$template no longer has the user/password lines this script replaces"
done
# The monitor's config for tools outside the swarm (rally monitor, the zenoh CLI), with the
# CA read from this folder instead of /run/secrets.
sed -e "s|/run/secrets/|$dir/|" "$dir/zenoh-monitor.json5" >"$dir/monitor-outside.json5"
echo "swarm-secrets: made the CA, the learner's certificate ($san) and the zenoh configs of learner, actor and monitor in $dir"
