#!/usr/bin/env bash
# Builds the CPU image `rally:latest` from the host's release binary (building it first when it
# is missing) and the libtorch libraries it loads, without compiling anything inside Docker.
#
# The PyPI torch that rally links is a CUDA build: libtorch.so lists libtorch_cuda.so as needed
# although rally takes no symbol from it (see scripts/torch-rpath.rs). The image's copies drop
# that entry (patchelf), so libtorch_cuda.so and the nvidia/* libraries (GBs) stay out;
# libtorch_cpu.so itself needs only libcudart and libcupti (5 MB) of CUDA.
# `rally doctor` then reports "CUDA available: false". The Dockerfile checks with ldd that
# nothing is missing.
#
# Usage: deploy/build-images.sh [TAG]   (default rally:latest)
# Environment: RALLY_BINARY (default target/release/rally), LIBTORCH (default .venv/libtorch).
set -euo pipefail
cd "$(dirname "$0")/.."

TAG=${1:-rally:latest}
BINARY=${RALLY_BINARY:-target/release/rally}
LIBTORCH=${LIBTORCH:-.venv/libtorch}
CONTEXT=deploy/build
# What libtorch needs of CUDA even on a CPU (libtorch_cpu.so links them).
CUDA_RUNTIME=(libcudart.so.13 libcupti.so.13)
# Needed entries removed from the copies: CUDA-only libraries nothing references by symbol.
CUDA_ONLY=(libtorch_cuda.so libc10_cuda.so)

die() { echo "build-images: $*" >&2; exit 1; }

command -v docker >/dev/null || die "docker is not installed"
docker info >/dev/null 2>&1 || die "cannot reach the Docker engine (is it running? are you in the docker group?)"
command -v patchelf >/dev/null || die "patchelf is missing; install it with: apt-get install patchelf"

if [ ! -x "$BINARY" ]; then
    echo "build-images: $BINARY is missing; building it (make build)"
    make build
fi
[ -d "$LIBTORCH/lib" ] || die "no libtorch at $LIBTORCH/lib (run scripts/setup-torch.sh, or set LIBTORCH)"
torch_lib=$(cd "$LIBTORCH/lib" && pwd -P)
nvidia_lib=$(cd "$torch_lib/../.." && pwd -P)/nvidia

docker image inspect debian:bookworm-slim >/dev/null 2>&1 || docker pull debian:bookworm-slim ||
    die "no debian:bookworm-slim image and none could be pulled; make it with deploy/make-base-image.sh"

rm -rf "$CONTEXT"
mkdir -p "$CONTEXT/lib"
cp deploy/Dockerfile "$CONTEXT/Dockerfile"
cp "$BINARY" "$CONTEXT/rally"
# Debug info (release has debug = 1) is of no use in the image and is most of the binary.
strip --strip-debug "$CONTEXT/rally"

# libtorch's own libraries that the binary loads, found the way the loader finds them.
for lib in libtorch.so libtorch_cpu.so libc10.so libgomp.so.1; do
    cp "$torch_lib/$lib" "$CONTEXT/lib/"
done
for lib in "${CUDA_RUNTIME[@]}"; do
    found=$(find "$nvidia_lib" -name "$lib" -print -quit)
    [ -n "$found" ] || die "$lib not found under $nvidia_lib"
    cp "$found" "$CONTEXT/lib/"
done
for file in "$CONTEXT/rally" "$CONTEXT/lib/libtorch.so"; do
    for lib in "${CUDA_ONLY[@]}"; do
        if patchelf --print-needed "$file" | grep -qx "$lib"; then
            patchelf --remove-needed "$lib" "$file"
        fi
    done
done
# Their static symbol tables (about 90 MB of libtorch_cpu.so) are of no use to the loader;
# --strip-unneeded keeps the dynamic symbols.
strip --strip-unneeded "$CONTEXT"/lib/*
# The host's rpath (this checkout's .venv) means nothing in the image.
patchelf --set-rpath /opt/rally/lib "$CONTEXT/rally"

# Anything else the binary needs must come from the base image: say so before docker does.
missing=$(LD_LIBRARY_PATH="$CONTEXT/lib" ldd "$CONTEXT/rally" | awk '/not found/ {print $1}')
[ -z "$missing" ] || die "libraries not found for the image: $missing"

echo "build-images: context $(du -sh "$CONTEXT" | cut -f1); docker build -t $TAG"
docker build -t "$TAG" "$CONTEXT"
echo "build-images: built $TAG ($(docker image inspect -f '{{.Size}}' "$TAG") bytes)"
