#!/usr/bin/env bash
# The main job on the embedded default, on loopback: the learner and an actor on this machine.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
port=$(.venv/bin/python -c 'import socket; s=socket.socket(); s.bind(("127.0.0.1", 0)); print(s.getsockname()[1])')
endpoint="tcp/127.0.0.1:$port"
run="quickstart-$$"
echo "==> learner probe on $endpoint, actor probe connecting to it"
target/release/valex-learner probe --listen "$endpoint" --run "$run" --timeout 30 &
learner=$!
trap 'kill $learner 2>/dev/null || true' EXIT
.venv/bin/valex probe --connect "$endpoint" --run "$run"
wait $learner
