#!/usr/bin/env bash
# Certificates and zenoh configs for the manifests here, as Secrets and a ConfigMap (valex-zenoh)
# applied with kubectl: valex-certs (ca.pem and the router's and the learner's key pairs, each pod
# projecting its own) and one valex-actor-<i> per actor (ca.pem and that actor's pair only):
#   deploy/kubernetes/make-secrets.sh [--files-only] RUN N_ACTORS [OUT_DIR]
# --files-only writes OUT_DIR (each Secret's files in OUT_DIR/secret/<name>, the ConfigMap's in
# OUT_DIR/zenoh) and stops before kubectl (deploy/kubernetes/pods.py mounts them as the pods would
# see them). Actor i is valex-actor-<i> (actors.py's StatefulSets). The CA key stays in OUT_DIR
# (default ./valex-k8s-certs): keep it, to add certificates later, and off the cluster.
set -euo pipefail
[ "${1:-}" = -h ] || [ "${1:-}" = --help ] && { sed -n '2,10p' "$0" | sed 's/^# \{0,1\}//'; exit 0; }
apply=1
[ "${1:-}" = --files-only ] && { apply=0; shift; }
[ $# -ge 2 ] || { echo "usage: $0 [--files-only] RUN N_ACTORS [OUT_DIR]" >&2; exit 2; }
run=$1 n=$2 out=${3:-valex-k8s-certs}
here=$(cd "$(dirname "$0")/.." && pwd)
actors=$(for i in $(seq 0 $((n - 1))); do echo "valex-actor-$i"; done)
bash "$here/certs/make-certs.sh" "$out" router=router,DNS:valex-router learner=learner $(printf 'actor=%s ' $actors)
mkdir -p "$out/zenoh"
make="python3 $here/zenoh/make-config.py"
$make router --certs "$out" --mount /etc/valex/certs --name router --run "$run" --actors $actors --learner learner -o "$out/zenoh/router.json5"
for name in learner $actors; do
  $make client --certs "$out" --mount /etc/valex/certs --name "$name" -o "$out/zenoh/$name.json5"
done
# Each Secret's files, apart: an actor's Secret holds no other key.
rm -rf "$out/secret"
mkdir -p "$out/secret/valex-certs"
cp "$out/ca.pem" "$out/router.pem" "$out/router.key" "$out/learner.pem" "$out/learner.key" "$out/secret/valex-certs/"
for a in $actors; do
  mkdir -p "$out/secret/$a"
  cp "$out/ca.pem" "$out/$a.pem" "$out/$a.key" "$out/secret/$a/"
done
[ $apply = 1 ] || exit 0
for d in "$out"/secret/*/; do
  kubectl create secret generic "$(basename "$d")" --dry-run=client -o yaml --from-file="$d" | kubectl apply -f -
done
kubectl create configmap valex-zenoh --dry-run=client -o yaml --from-file="$out/zenoh" | kubectl apply -f -
