#!/usr/bin/env bash
# Build the local base image `overseer-base:bookworm` without pulling from any registry:
# debootstrap a minimal Debian bookworm (its python3 is CPython 3.11, so wheels built on
# a 3.11 host install as they are) and `docker import` it.  The root filesystem tarball
# is cached (default /var/cache/overseer) so later runs on the same machine skip the
# debootstrap; a new machine builds it from the Debian mirror.
#
#   docker/base-image.sh [TAG]        env: OVERSEER_DOCKER_CACHE, DEBIAN_MIRROR, FORCE=1
set -euo pipefail
TAG=${1:-${BASE_IMAGE:-overseer-base:bookworm}}
CACHE=${OVERSEER_DOCKER_CACHE:-/var/cache/overseer}
MIRROR=${DEBIAN_MIRROR:-http://deb.debian.org/debian}
# python3 + venv for the services, libosmesa6 for offscreen snapshots, libgomp1 for
# Pinocchio (OpenMP), tini as PID 1
PKGS=python3,python3-venv,libosmesa6,libgl1,libgomp1,tini,ca-certificates
key=$(printf '%s %s' "$PKGS" bookworm | sha256sum | cut -c1-12)
tarball="$CACHE/base-bookworm-$key.tar.gz"

if [ "${FORCE:-0}" != 1 ] && docker image inspect "$TAG" >/dev/null 2>&1 \
   && [ "$(docker image inspect -f '{{index .Config.Labels "overseer.base"}}' "$TAG" 2>/dev/null)" = "$key" ]; then
  echo "base-image: $TAG is up to date ($key)"
  exit 0
fi
mkdir -p "$CACHE"
if [ "${FORCE:-0}" = 1 ] || [ ! -s "$tarball" ]; then
  command -v debootstrap >/dev/null || { echo "base-image: debootstrap is not installed (scripts/ci-docker-deps.sh)" >&2; exit 1; }
  root=$(mktemp -d /tmp/overseer-rootfs.XXXXXX)
  trap 'rm -rf "$root"' EXIT
  echo "base-image: debootstrap bookworm ($PKGS) from $MIRROR into $root"
  t0=$(date +%s)
  debootstrap --variant=minbase --include="$PKGS" bookworm "$root" "$MIRROR" >"$CACHE/debootstrap.log" 2>&1 \
    || { tail -20 "$CACHE/debootstrap.log" >&2; exit 1; }
  rm -rf "$root"/var/lib/apt/lists/* "$root"/var/cache/apt/*.bin "$root"/var/cache/apt/archives/*.deb \
         "$root"/usr/share/doc/* "$root"/usr/share/man/* "$root"/usr/share/locale/*
  tar -C "$root" --numeric-owner -czf "$tarball.tmp" .
  mv "$tarball.tmp" "$tarball"
  echo "base-image: rootfs $(du -h "$tarball" | cut -f1) in $(( $(date +%s) - t0 )) s -> $tarball"
else
  echo "base-image: using cached rootfs $tarball"
fi
docker import \
  --change 'ENV PATH=/usr/local/sbin:/usr/local/bin:/usr/sbin:/usr/bin:/sbin:/bin LANG=C.UTF-8' \
  --change "LABEL overseer.base=$key" \
  --change 'CMD ["/bin/bash"]' \
  "$tarball" "$TAG" >/dev/null
echo "base-image: imported $TAG"
