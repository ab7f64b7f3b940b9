#!/usr/bin/env bash
# Build the wheelhouse the image installs from: `pip wheel` of overseer's runtime
# dependencies, pinned to the versions in the host's .venv (so the containers run what
# the tests ran), with the host's CPython 3.11 (the base image's python3 is 3.11 too).
# Cached per pin set under $OVERSEER_DOCKER_CACHE (default /var/cache/overseer).
#
#   docker/wheelhouse.sh OUTDIR          prints the wheelhouse folder it filled
set -euo pipefail
cd "$(dirname "$0")/.."
OUT=${1:?usage: docker/wheelhouse.sh OUTDIR}
CACHE=${OVERSEER_DOCKER_CACHE:-/var/cache/overseer}
PY=${PY:-.venv/bin/python}
"$PY" -c 'import sys; assert sys.version_info[:2] == (3, 11), f"need CPython 3.11 for the bookworm image, not {sys.version}"'
mkdir -p "$CACHE" "$OUT"
pins=$(mktemp); trap 'rm -f "$pins"' EXIT
"$PY" -m pip freeze --exclude-editable --all 2>/dev/null | grep -v -E '^(overseer|pip|setuptools|wheel)==' | grep '==' >"$pins" || true
key=$( { sed -n '/^dependencies/,/^]/p' pyproject.toml; cat "$pins"; } | sha256sum | cut -c1-12)
house="$CACHE/wheelhouse-$key"
if [ ! -f "$house/.complete" ]; then
  echo "wheelhouse: pip wheel into $house" >&2
  rm -rf "$house"; mkdir -p "$house"
  t0=$(date +%s)
  # runtime dependencies only (not the dev extra), pinned by the host's environment
  "$PY" -m pip wheel -q --wheel-dir "$house" --constraint "$pins" \
      $("$PY" - <<'PYEOF'
import tomllib
print(" ".join(f"'{d}'" if False else d.replace(" ", "") for d in tomllib.load(open("pyproject.toml", "rb"))["project"]["dependencies"]))
PYEOF
) >"$CACHE/wheelhouse.log" 2>&1 || { grep -v 'is ignored: it is neither' "$CACHE/wheelhouse.log" | tail -30 >&2; exit 1; }
  touch "$house/.complete"
  echo "wheelhouse: $(ls "$house" | wc -l) wheels, $(du -sh "$house" | cut -f1) in $(( $(date +%s) - t0 )) s" >&2
else
  echo "wheelhouse: cached $house ($(ls "$house" | wc -l) wheels)" >&2
fi
cp -a "$house"/*.whl "$OUT"/
echo "$OUT"
