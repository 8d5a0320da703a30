#!/usr/bin/env bash
# The main job on the embedded default: the learner plus two local actors on loopback train M1
# (PPO) on Hopper-v5 (configs/quickstart.toml), then evaluate πi and print the result.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
port=$(.venv/bin/python -c 'import socket; s=socket.socket(); s.bind(("127.0.0.1", 0)); print(s.getsockname()[1])')
run_dir="runs/quickstart-$(date +%Y%m%d-%H%M%S)"
echo "==> training: valex-learner train --config configs/quickstart.toml --local-actors 2 --run-dir $run_dir"
exec target/release/valex-learner train --config configs/quickstart.toml --local-actors 2 \
  --run-dir "$run_dir" --listen "tcp/127.0.0.1:$port" "$@"
