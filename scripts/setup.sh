#!/usr/bin/env bash
# Idempotent set-up for a fresh machine (Rust toolchain, Python 3.11 + pip, gcc): release build
# of the learner, the project's .venv with the valex package (editable), its test extras (pytest,
# ruff, mypy, kubernetes-validate for the manifests), the envpool extra (the envpool backend's tests
# need it) and the dmc and robotics extras (dm_control tasks through Shimmy, Gymnasium-Robotics'
# mazes: their presets and tests need them).
set -euo pipefail
cd "$(dirname "$0")/.."

PYTHON=${PYTHON:-python3}
if [ ! -x .venv/bin/python ]; then
  echo "==> creating .venv"
  "$PYTHON" -m venv .venv
fi
# Reinstall only when the package's requirements changed.
stamp=.venv/.valex-installed
if [ ! -f "$stamp" ] || [ actor-py/pyproject.toml -nt "$stamp" ]; then
  echo "==> installing actor-py into .venv (gymnasium, mujoco, highway-env, eclipse-zenoh, numpy, envpool, dm_control, gymnasium-robotics)"
  .venv/bin/pip install -q --upgrade pip
  .venv/bin/pip install -q -e "actor-py[test,envpool,dmc,robotics]"
  touch "$stamp"
fi
echo "==> cargo build --release (first build of zenoh takes several minutes)"
cargo build --release --workspace --bins --examples
