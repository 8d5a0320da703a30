#!/usr/bin/env bash
# Builds the image of the manifests (valex:<version of actor-py>, the tag they pin) with Debian's daemonless builder, from what
# these machines reach (no image registry): mmdebstrap makes a bookworm root file system, the
# learner comes from this checkout's release build, actor-py and its dependencies as wheels
# (pip wheel, PyPI). Then it runs the image's entry points once: valex-learner and valex-actor
# --help, and a two-iteration training inside the image (the learner starting a local actor).
#   deploy/kubernetes/build-image.sh [WORK_DIR]    # root; tools: apt-get install buildah mmdebstrap
# Image storage (vfs driver, chroot isolation: no daemon, no overlay mounts) is WORK_DIR/storage;
# `buildah --root WORK_DIR/storage push valex:0.1.0 ...` sends it to a registry.
set -euo pipefail
root=$(cd "$(dirname "$0")/../.." && pwd)
work=${1:-$(mktemp -d /tmp/valex-image-XXXXXX)}
mkdir -p "$work" && work=$(cd "$work" && pwd)
for tool in buildah mmdebstrap; do
  command -v $tool >/dev/null || { echo "error: $tool is not installed (apt-get install $tool)" >&2; exit 1; }
done
[ -x "$root/target/release/valex-learner" ] || { echo "error: no release build (scripts/setup.sh)" >&2; exit 1; }
ctx=$work/context
tag=valex:$(sed -n 's/^version = "\(.*\)"/\1/p' "$root/actor-py/pyproject.toml")
rm -rf "$ctx" && mkdir -p "$ctx"
echo "==> mmdebstrap bookworm (minbase + python3, venv, CA certificates)"
mmdebstrap --quiet --variant=minbase --include=python3,python3-venv,ca-certificates bookworm "$ctx/rootfs.tar"
echo "==> wheels of actor-py and its dependencies"
# From a copy: building the valex wheel leaves a build/ folder in the source tree.
rm -rf "$work/actor-py" && cp -r "$root/actor-py" "$work/actor-py"
"$root/.venv/bin/pip" wheel --quiet --wheel-dir "$ctx/wheels" "$work/actor-py"
cp "$root/target/release/valex-learner" "$ctx/"
cp -r "$root/configs" "$ctx/"
b() { buildah --root "$work/storage" --runroot "$work/run" --storage-driver vfs "$@"; }
echo "==> buildah build"
b build --isolation chroot --layers=false -f "$root/deploy/kubernetes/Dockerfile" -t "$tag" "$ctx"
ctr=$(b from "$tag")
trap 'b rm "$ctr" >/dev/null 2>&1 || true' EXIT
run() { echo "+ $*"; b run --isolation chroot "$ctr" -- "$@"; }
echo "==> the entry points"
run valex-learner --help >/dev/null
run valex-actor --help >/dev/null
run valex-learner train --config configs/hopper-m1.toml --local-actors 1 --total-steps 4096 \
  --set eval.episodes=1 --run-dir /tmp/run
run python3 -c 'import json; rows = open("/tmp/run/metrics.jsonl").read().splitlines(); print("trained", json.loads(rows[-1])["global_step"], "steps")'
b images --format '{{.Name}}:{{.Tag}} {{.Size}}' "$tag"
echo "image $tag built and ran; storage $work/storage"
