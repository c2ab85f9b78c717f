#!/usr/bin/env bash
# Makes the image `debian:bookworm-slim` on a machine that cannot pull from a registry, with
# debootstrap (minbase variant). Does nothing when the image is already there; on a machine that
# can pull, there is no need to run it: the Dockerfiles pull the official image by the same name.
#
# Usage: deploy/make-base-image.sh [MIRROR]   (default http://deb.debian.org/debian; needs root)
set -euo pipefail

IMAGE=debian:bookworm-slim
MIRROR=${1:-http://deb.debian.org/debian}

if docker image inspect "$IMAGE" >/dev/null 2>&1; then
    echo "make-base-image: $IMAGE already exists; nothing to do"
    exit 0
fi
if [ "$(id -u)" != 0 ]; then
    echo "make-base-image: debootstrap needs root (run with sudo)" >&2
    exit 1
fi
if ! command -v debootstrap >/dev/null; then
    echo "make-base-image: debootstrap is missing; install it with: apt-get install debootstrap" >&2
    exit 1
fi

root=$(mktemp -d /tmp/rally-bookworm.XXXXXX)
trap 'rm -rf "$root"' EXIT
echo "make-base-image: debootstrap bookworm from $MIRROR into $root (a few minutes)"
debootstrap --variant=minbase bookworm "$root" "$MIRROR" >"$root.log" 2>&1 || {
    tail -n 30 "$root.log" >&2
    echo "make-base-image: debootstrap failed (full log: $root.log)" >&2
    exit 1
}
rm -f "$root.log"
# Like the official slim image: no apt lists or package caches, no docs or man pages.
rm -rf "$root"/var/lib/apt/lists/* "$root"/var/cache/apt/*.bin "$root"/var/cache/apt/archives/*.deb \
    "$root"/usr/share/doc/* "$root"/usr/share/man/* "$root"/usr/share/info/* "$root"/usr/share/locale/*
tar --numeric-owner -C "$root" -c . | docker import --change 'CMD ["bash"]' - "$IMAGE"
echo "make-base-image: made $IMAGE ($(docker image inspect -f '{{.Size}}' "$IMAGE") bytes)"
