#!/usr/bin/env bash
# Make a private CA and the certificates the TLS profiles expect, with the openssl CLI.
#
#   deploy/zenoh/make-certs.sh DIR [ROUTER_HOST ...]
#
# DIR gets ca.pem (give it to every machine), router.pem/router-key.pem (router host only),
# client.pem/client-key.pem (robot-sim, camera, reward, tools) and controller.pem/controller-key.pem
# (controller host only). The certificate's common name (CN) is the identity the access-control
# profile checks: only CN=controller may publish joint commands.
# The router certificate names localhost and 127.0.0.1 plus every ROUTER_HOST (a DNS name or an IP
# address), because clients verify the name they connect to.
set -euo pipefail

if [[ $# -lt 1 || $1 == -h || $1 == --help ]]; then
  sed -n '2,11p' "$0" | sed 's/^# \{0,1\}//'
  exit 2
fi
dir=$1
shift
days=${EYEHAND_CERT_DAYS:-825}
mkdir -p "$dir"
cd "$dir"

san="DNS:localhost,IP:127.0.0.1"
for host in "$@"; do
  if [[ $host =~ ^[0-9.]+$ || $host == *:* ]]; then san+=",IP:$host"; else san+=",DNS:$host"; fi
done

# EC P-256 keys: small, fast, and accepted by rustls (which zenoh uses).
key() { openssl genpkey -algorithm EC -pkeyopt ec_paramgen_curve:P-256 -out "$1" 2>/dev/null; chmod 600 "$1"; }

if [[ ! -f ca.pem ]]; then
  key ca-key.pem
  openssl req -x509 -new -key ca-key.pem -sha256 -days "$days" -subj "/CN=eyehand test CA" \
    -addext "basicConstraints=critical,CA:TRUE" -addext "keyUsage=critical,keyCertSign,cRLSign" -out ca.pem
fi

leaf() {  # leaf NAME SAN EKU
  local name=$1 alt=$2 eku=$3 ext
  key "$name-key.pem"
  ext=$(mktemp)
  printf 'basicConstraints=critical,CA:FALSE\nkeyUsage=critical,digitalSignature,keyEncipherment\nextendedKeyUsage=%s\nsubjectAltName=%s\n' \
    "$eku" "$alt" >"$ext"
  openssl req -new -key "$name-key.pem" -subj "/CN=$name" -out "$name.csr"
  openssl x509 -req -in "$name.csr" -CA ca.pem -CAkey ca-key.pem -CAcreateserial -sha256 -days "$days" \
    -extfile "$ext" -out "$name.pem" 2>/dev/null
  rm -f "$name.csr" "$ext"
}

leaf router "$san" "serverAuth,clientAuth"
leaf client "DNS:client" "clientAuth"
leaf controller "DNS:controller" "clientAuth"
echo "certificates in $(pwd): ca.pem router.pem client.pem controller.pem (+ *-key.pem)"
