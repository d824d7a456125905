#!/usr/bin/env bash
# The certificates of the secure files' mutual TLS (deploy/zenoh/*-secure.json5), made with
# Debian's openssl: a deployment CA, the router's certificate for the address the robots dial,
# and one client certificate per node (its common name is the node's user name). Keys are
# P-256, PKCS#8 PEM, readable by their owner only.
#
#   bash deploy/zenoh/make-certs.sh DIR ADDRESS NODE...
#   bash deploy/zenoh/make-certs.sh /etc/diverwatch/certs 192.168.2.1 auv-1 auv-2 topside
#
# Copy ca.crt everywhere, router.{crt,key} to the topside's router, NODE.{crt,key} to that
# node only. ca.key signs new nodes: keep it off the robots.
set -euo pipefail
[ $# -ge 3 ] || { echo "usage: $0 DIR ADDRESS NODE..." >&2; exit 2; }
dir=$1
address=$2
shift 2
command -v openssl >/dev/null || { echo "$0: openssl is missing (Debian package openssl)" >&2; exit 1; }
mkdir -p "$dir"
cd "$dir"
umask 077
if [[ $address =~ ^[0-9.]+$ || $address == *:* ]]; then san="IP:$address"; else san="DNS:$address"; fi
key() { openssl genpkey -algorithm EC -pkeyopt ec_paramgen_curve:P-256 -out "$1" 2>/dev/null; }
[ -f ca.key ] || key ca.key
[ -f ca.crt ] || openssl req -x509 -key ca.key -days 3650 -subj "/CN=diverwatch deployment CA" \
  -addext "basicConstraints=critical,CA:TRUE" -addext "keyUsage=critical,keyCertSign,cRLSign" -out ca.crt
# sign NAME EXTENSIONS: NAME.key and NAME.crt signed by the CA.
sign() {
  key "$1.key"
  openssl req -new -key "$1.key" -subj "/CN=$1" -out "$1.csr"
  openssl x509 -req -in "$1.csr" -CA ca.crt -CAkey ca.key -CAcreateserial -days 825 -out "$1.crt" \
    -extfile <(printf '%s\n' "$2" | tr ';' '\n') 2>/dev/null
  rm -f "$1.csr"
}
sign router "subjectAltName=$san;extendedKeyUsage=serverAuth;basicConstraints=critical,CA:FALSE"
for node in "$@"; do
  sign "$node" "subjectAltName=DNS:$node;extendedKeyUsage=clientAuth;basicConstraints=critical,CA:FALSE"
done
chmod 644 ca.crt ./*.crt
echo "make-certs: CA, router ($san) and ${#} node certificates in $(pwd)"
