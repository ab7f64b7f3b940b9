#!/usr/bin/env bash
# Make a private CA and a router certificate for the TLS variant of the bus
# (docker/zenoh/router-secure-tls.json5).  Keys never leave OUTDIR; only ca.pem is
# given to the services (their OVERSEER_ZENOH_CONFIG sets root_ca_certificate).
#
#   docker/zenoh/make-certs.sh [OUTDIR] [ROUTER_NAME...]   (default: docker/zenoh/tls localhost)
set -euo pipefail
OUT=${1:-docker/zenoh/tls}
shift || true
NAMES=("${@:-localhost}")
mkdir -p "$OUT"
umask 077
san=$(printf 'DNS:%s,' "${NAMES[@]}")
san="${san}IP:127.0.0.1"
openssl req -x509 -newkey rsa:2048 -nodes -days 365 -subj "/CN=overseer cell CA" \
  -keyout "$OUT/ca-key.pem" -out "$OUT/ca.pem" 2>/dev/null
openssl req -newkey rsa:2048 -nodes -subj "/CN=${NAMES[0]}" \
  -keyout "$OUT/server-key.pem" -out "$OUT/server.csr" 2>/dev/null
printf 'subjectAltName=%s\nbasicConstraints=CA:FALSE\nkeyUsage=digitalSignature,keyEncipherment\nextendedKeyUsage=serverAuth\n' \
  "$san" > "$OUT/server.ext"
openssl x509 -req -in "$OUT/server.csr" -CA "$OUT/ca.pem" -CAkey "$OUT/ca-key.pem" -CAcreateserial \
  -days 365 -extfile "$OUT/server.ext" -out "$OUT/server.pem" 2>/dev/null
rm -f "$OUT/server.csr" "$OUT/server.ext" "$OUT/ca.srl"
chmod 644 "$OUT/ca.pem" "$OUT/server.pem"
echo "certificates in $OUT: ca.pem (give to clients), server.pem + server-key.pem (router only)"
