#!/usr/bin/env bash
# Generate the certificates of the secure Zenoh profile (deploy/zenoh/*-secure.json5):
# a CA, the router's server certificate and one client certificate per service, whose
# common name (CN) is what the router's access-control list matches.
#
#   deploy/make-certs.sh [--out DIR] [--days N] [--san DNS:host|IP:addr]... [--force]
#
# DIR (default deploy/certs, git-ignored) gets:
#   ca.pem, ca.key                         the CA (keep ca.key off the car: it signs new identities)
#   <name>/{ca.pem,cert.pem,key.pem}       for router and every client identity below
# The router certificate names `router`, `localhost` and 127.0.0.1; add the address the
# clients dial (e.g. --san IP:192.168.1.20 --san DNS:fcp-router.lan) for a router on another machine.
# Keys are ECDSA P-256, mode 0600, readable by the user running this script (the container user
# of deploy/Dockerfile is uid 1000: run the script as that uid or chown DIR to it).
set -euo pipefail

here="$(cd "$(dirname "$0")" && pwd)"
out="$here/certs"
days=825
force=0
sans=("DNS:router" "DNS:localhost" "IP:127.0.0.1")
# Client identities: the six stages, the recorder, and `operator` for fcp status / swap / record from a workstation.
clients=(perception_proc decision bounds optimizer tracker vehicle_bridge recorder operator)

while [[ $# -gt 0 ]]; do
    case "$1" in
        --out) out="$2"; shift 2 ;;
        --days) days="$2"; shift 2 ;;
        --san) sans+=("$2"); shift 2 ;;
        --force) force=1; shift ;;
        -h|--help) sed -n '2,14p' "$0" | sed 's/^# \{0,1\}//'; exit 0 ;;
        *) echo "make-certs.sh: unknown argument $1 (see --help)" >&2; exit 2 ;;
    esac
done
command -v openssl >/dev/null || { echo "make-certs.sh: openssl not found (apt-get install openssl)" >&2; exit 1; }
if [[ -e "$out/ca.key" && $force -eq 0 ]]; then
    echo "make-certs.sh: $out/ca.key exists; --force to replace every certificate" >&2
    exit 1
fi

umask 077
mkdir -p "$out"
tmp="$(mktemp -d)"
trap 'rm -rf "$tmp"' EXIT

newkey() { openssl genpkey -algorithm EC -pkeyopt ec_paramgen_curve:P-256 -out "$1" 2>/dev/null; }

newkey "$out/ca.key"
openssl req -x509 -new -key "$out/ca.key" -sha256 -days "$days" -subj "/CN=fcp-ca" \
    -addext "basicConstraints=critical,CA:TRUE" -addext "keyUsage=critical,keyCertSign,cRLSign" \
    -out "$out/ca.pem"

issue() {  # issue NAME EXTENDED_KEY_USAGE [SAN]
    local name="$1" eku="$2" san="${3:-}" dir="$out/$1"
    mkdir -p "$dir"
    newkey "$dir/key.pem"
    openssl req -new -key "$dir/key.pem" -subj "/CN=$name" -out "$tmp/$name.csr"
    {
        echo "basicConstraints=critical,CA:FALSE"
        echo "keyUsage=critical,digitalSignature"
        echo "extendedKeyUsage=$eku"
        # rustls wants a subjectAltName on every end-entity certificate; a client's is its CN.
        echo "subjectAltName=${san:-DNS:${name//_/-}}"
    } >"$tmp/$name.ext"
    openssl x509 -req -in "$tmp/$name.csr" -CA "$out/ca.pem" -CAkey "$out/ca.key" -CAcreateserial \
        -CAserial "$tmp/ca.srl" -sha256 -days "$days" -extfile "$tmp/$name.ext" -out "$dir/cert.pem" 2>/dev/null
    cp "$out/ca.pem" "$dir/ca.pem"
    chmod 0644 "$dir/cert.pem" "$dir/ca.pem"
    chmod 0755 "$dir"
}

issue router serverAuth "$(IFS=,; echo "${sans[*]}")"
for c in "${clients[@]}"; do
    issue "$c" clientAuth
done
chmod 0644 "$out/ca.pem"
chmod 0755 "$out"
echo "wrote CA and certificates for router, ${clients[*]} to $out"
