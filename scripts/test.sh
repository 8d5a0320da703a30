#!/usr/bin/env bash
# Every test: Rust (unit, property, golden, integration) and Python (golden, robustness,
# loopback transport, numerics references). Builds and installs what it needs first.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
echo "==> cargo test --release"
cargo test --release --workspace
echo "==> pytest"
.venv/bin/python -m pytest -q tests
