#!/usr/bin/env bash
# Build the overseer image (default tag overseer:local) from the local base image and a
# wheelhouse built on the host; nothing is pulled from a registry.
#
#   docker/build-image.sh [TAG]       env: BASE_IMAGE (default overseer-base:bookworm)
set -euo pipefail
cd "$(dirname "$0")/.."
TAG=${1:-${OVERSEER_IMAGE:-overseer:local}}
BASE=${BASE_IMAGE:-overseer-base:bookworm}
docker image inspect "$BASE" >/dev/null 2>&1 || docker/base-image.sh "$BASE"
ctx=$(mktemp -d /tmp/overseer-image.XXXXXX)
trap 'rm -rf "$ctx"' EXIT
mkdir -p "$ctx/wheels" "$ctx/src"
docker/wheelhouse.sh "$ctx/wheels" >/dev/null
# the source files git knows or would add (no .venv, caches or outputs)
git ls-files -z --cached --others --exclude-standard des services models pyproject.toml README.md | tar --null -T - -cf - | tar -C "$ctx/src" -xf -
cp docker/Dockerfile "$ctx/Dockerfile"
t0=$(date +%s)
docker build -q --build-arg BASE_IMAGE="$BASE" -t "$TAG" "$ctx" >/dev/null
echo "build-image: $TAG built in $(( $(date +%s) - t0 )) s ($(docker image inspect -f '{{.Size}}' "$TAG" | awk '{printf "%.0f MB", $1/1e6}'))"
