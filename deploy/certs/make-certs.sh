#!/usr/bin/env bash
# A test certificate authority and one certificate per zenoh participant, for TLS with mutual
# authentication (deploy/README.md "TLS and access control"). The router's access control binds
# each actor to its keys by the certificate's common name, so an actor's CN must be its --actor-id.
#
#   deploy/certs/make-certs.sh [--days N] OUT_DIR ROLE=NAME[,SAN...] ...
#
# ROLE is actor, learner, router, env-server or env-client; NAME becomes the CN (actors: the actor id). SANs name where a
# listener is reached (checked by clients: verify_name_on_connect), e.g. IP:10.0.0.5 or
# DNS:learner.example; DNS:NAME is always added. Writes OUT_DIR/ca.pem (trust anchor, give it to
# everyone), OUT_DIR/ca.key (keep it off the hosts), and OUT_DIR/NAME.pem + NAME.key per name.
# An existing CA in OUT_DIR is reused, so certificates can be added later. For tests and small
# clusters: a production CA should be your organisation's.
set -euo pipefail

usage() { sed -n '2,13p' "$0" | sed 's/^# \{0,1\}//'; exit "${1:-0}"; }
days=365
while [ $# -gt 0 ]; do
  case "$1" in
    -h|--help) usage 0 ;;
    --days) days=${2:?--days needs a number}; shift 2 ;;
    *) break ;;
  esac
done
[ $# -ge 2 ] || { echo "error: need OUT_DIR and at least one ROLE=NAME" >&2; usage 2 >&2; }
command -v openssl >/dev/null || { echo "error: openssl is not on PATH" >&2; exit 1; }
out=$1; shift
mkdir -p "$out"
umask 077

if [ ! -f "$out/ca.pem" ]; then
  openssl req -x509 -new -nodes -newkey ec -pkeyopt ec_paramgen_curve:P-256 -sha256 -days "$days" \
    -subj "/CN=valex test CA" -keyout "$out/ca.key" -out "$out/ca.pem" \
    -addext "basicConstraints=critical,CA:TRUE" -addext "keyUsage=critical,keyCertSign,cRLSign" 2>/dev/null
fi

for spec in "$@"; do
  role=${spec%%=*}
  rest=${spec#*=}
  name=${rest%%,*}
  case "$role" in actor|learner|router|env-server|env-client) ;;
    *) echo "error: $spec: ROLE must be actor, learner, router, env-server or env-client" >&2; exit 2 ;; esac
  # The same rule as protocol/src/keys.rs: an actor id is one key-expression chunk.
  [[ "$name" =~ ^[A-Za-z0-9_.-]{1,128}$ ]] || { echo "error: $spec: NAME must be 1-128 characters of A-Z a-z 0-9 _ - ." >&2; exit 2; }
  san="DNS:$name"
  [ "$rest" != "$name" ] && san="$san,${rest#*,}"
  openssl req -new -nodes -newkey ec -pkeyopt ec_paramgen_curve:P-256 -subj "/CN=$name" \
    -keyout "$out/$name.key" -out "$out/$name.csr" 2>/dev/null
  # Every certificate may serve and connect: a learner listens (as the router) or connects (to zenohd).
  openssl x509 -req -in "$out/$name.csr" -CA "$out/ca.pem" -CAkey "$out/ca.key" -CAcreateserial \
    -days "$days" -sha256 -out "$out/$name.pem" -extfile <(printf '%s\n' \
      "basicConstraints=CA:FALSE" "keyUsage=critical,digitalSignature" \
      "extendedKeyUsage=serverAuth,clientAuth" "subjectAltName=$san") 2>/dev/null
  rm -f "$out/$name.csr"
  echo "$role $name: $out/$name.pem $out/$name.key ($san)"
done
rm -f "$out/ca.srl"
