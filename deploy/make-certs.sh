#!/usr/bin/env bash
# Makes a private certificate authority and the router's TLS certificate for a DYLEMA field
# network (docs/deployment.md), with openssl.
#
#   deploy/make-certs.sh OUTDIR [SAN ...]
#
# SAN entries name the router as robots and stations reach it: IP:10.77.0.1, DNS:router.local
# (default: IP:127.0.0.1 DNS:localhost). Writes OUTDIR/ca.pem (give it to every robot and
# station: --tls-root-ca), OUTDIR/ca-key.pem (keep it offline), OUTDIR/router.pem and
# OUTDIR/router-key.pem (the router only). Extra client certificates for mutual TLS:
# CLIENTS="silo6 station1" deploy/make-certs.sh OUTDIR ... writes OUTDIR/<name>.pem/-key.pem
# (common name = name; usable in access_control "cert_common_names").
set -euo pipefail
command -v openssl >/dev/null || { echo "make-certs: openssl not found (apt-get install -y openssl)" >&2; exit 2; }
[ $# -ge 1 ] || { echo "usage: $0 OUTDIR [SAN ...]" >&2; exit 2; }
out=$1; shift
sans=("$@"); [ ${#sans[@]} -gt 0 ] || sans=(IP:127.0.0.1 DNS:localhost)
days=${DAYS:-825}
mkdir -p "$out"; umask 077
san=$(IFS=,; echo "${sans[*]}")

openssl req -x509 -newkey rsa:3072 -nodes -sha256 -days "$days" -subj "/CN=DYLEMA field CA" \
  -keyout "$out/ca-key.pem" -out "$out/ca.pem" \
  -addext "basicConstraints=critical,CA:TRUE" -addext "keyUsage=critical,keyCertSign,cRLSign" \
  2>/dev/null

issue() {  # issue NAME SAN EKU
  local name=$1 alt=$2 eku=$3 ext
  ext=$(mktemp)
  printf 'basicConstraints=CA:FALSE\nkeyUsage=critical,digitalSignature,keyEncipherment\nextendedKeyUsage=%s\n' "$eku" >"$ext"
  [ -n "$alt" ] && printf 'subjectAltName=%s\n' "$alt" >>"$ext"
  openssl req -newkey rsa:2048 -nodes -sha256 -subj "/CN=$name" -keyout "$out/$name-key.pem" \
    -out "$out/$name.csr" 2>/dev/null
  openssl x509 -req -in "$out/$name.csr" -CA "$out/ca.pem" -CAkey "$out/ca-key.pem" \
    -CAcreateserial -days "$days" -sha256 -extfile "$ext" -out "$out/$name.pem" 2>/dev/null
  rm -f "$out/$name.csr" "$ext"
}

issue router "$san" serverAuth,clientAuth
for c in ${CLIENTS:-}; do issue "$c" "DNS:$c" clientAuth,serverAuth; done
chmod 644 "$out"/ca.pem "$out"/router.pem
echo "make-certs: CA and router certificate (SAN $san) in $out"
