#!/usr/bin/env bash
# Debian packages the docker CI stage needs (not the project itself, so not in
# scripts/system-deps.sh): a Docker engine, docker-compose, and debootstrap for the local
# base image.  Installs only what is missing; needs root and apt-get.
set -euo pipefail
need=()
command -v dockerd >/dev/null 2>&1 || need+=(docker.io)
command -v docker-compose >/dev/null 2>&1 || docker compose version >/dev/null 2>&1 || need+=(docker-compose)
command -v debootstrap >/dev/null 2>&1 || need+=(debootstrap)
[ ${#need[@]} -eq 0 ] && exit 0
if [ "$(id -u)" != 0 ] || ! command -v apt-get >/dev/null 2>&1; then
  echo "ci-docker-deps: need root and apt-get to install ${need[*]}" >&2
  exit 1
fi
echo "ci-docker-deps: installing ${need[*]}"
export DEBIAN_FRONTEND=noninteractive
apt-get update -qq
apt-get install -y -qq --no-install-recommends "${need[@]}" iptables >/dev/null
