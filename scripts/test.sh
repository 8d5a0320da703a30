#!/usr/bin/env bash
# Every check: formatting and lints (rustfmt, clippy -D warnings, ruff, mypy), the docs build, then
# every test — Rust (unit, property, golden, layers, integration) and Python (golden,
# robustness, loopback transport, numerics references, documented commands). Builds and
# installs what it needs first.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
# The unit checks (tests/test_launchers.py) need systemd-analyze: only the tests do, so it is
# installed here rather than by setup.sh, which the quick start's training also runs.
if ! command -v systemd-analyze >/dev/null && [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null; then
  echo "==> apt-get install systemd (systemd-analyze, for the unit checks)"
  apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends systemd >/dev/null
fi
py_dirs=(actor-py bench deploy tests)
echo "==> cargo fmt --all --check"
cargo fmt --all --check
echo "==> ruff check, ruff format --check (${py_dirs[*]})"
.venv/bin/ruff check "${py_dirs[@]}"
.venv/bin/ruff format --check "${py_dirs[@]}"
# From actor-py/: its pyproject.toml holds mypy's settings, and valex is found there as source.
echo "==> mypy -p valex.protocol -p valex.envserver"
(cd actor-py && ../.venv/bin/mypy -p valex.protocol -p valex.envserver)
echo "==> cargo clippy --workspace --all-targets -- -D warnings"
cargo clippy --workspace --all-targets -- -D warnings
echo "==> cargo doc --no-deps (warnings are errors)"
RUSTDOCFLAGS="-D warnings" cargo doc --no-deps --workspace
echo "==> cargo test --release"
cargo test --release --workspace
echo "==> pytest"
.venv/bin/python -m pytest -q tests
