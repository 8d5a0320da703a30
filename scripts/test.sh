#!/usr/bin/env bash
# Every check: formatting and lints (rustfmt, clippy -D warnings, ruff, mypy), the docs build, then
# every test — Rust (unit, property, golden, layers, integration) and Python (golden,
# robustness, loopback transport, numerics references, documented commands). Builds and
# installs what it needs first.
#   scripts/test.sh            # everything (CI runs this)
#   scripts/test.sh --quick    # the inner loop: formatting, lints, the learner's and protocol's unit
#                              # tests, pytest without the slow and multihost markers (tests/conftest.py)
set -euo pipefail
cd "$(dirname "$0")/.."
quick=0
case "${1:-}" in
  --quick) quick=1 ;;
  "") ;;
  -h | --help) sed -n '2,8p' "$0" | sed 's/^# \{0,1\}//'; exit 0 ;;
  *) echo "usage: $0 [--quick]" >&2; exit 2 ;;
esac
bash scripts/setup.sh
# The unit checks (tests/test_launchers.py) need systemd-analyze: only the tests do, so it is
# installed here rather than by setup.sh, which the quick start's training also runs.
if ! command -v systemd-analyze >/dev/null && [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null; then
  echo "==> apt-get install systemd (systemd-analyze, for the unit checks)"
  apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends systemd >/dev/null
fi
py_dirs=(actor-py bench deploy tests tools lab)
echo "==> cargo fmt --all --check"
cargo fmt --all --check
echo "==> ruff check, ruff format --check (${py_dirs[*]})"
.venv/bin/ruff check "${py_dirs[@]}"
.venv/bin/ruff format --check "${py_dirs[@]}"
# From actor-py/: its pyproject.toml holds mypy's settings, and valex is found there as source.
echo "==> mypy -p valex.protocol -p valex.envserver"
(cd actor-py && ../.venv/bin/mypy -p valex.protocol -p valex.envserver)
if [ $quick = 1 ]; then
  echo "==> cargo test --release (learner and protocol unit tests)"
  cargo test --release -p valex-learner --lib
  cargo test --release -p valex-protocol --lib
  echo "==> pytest -m 'not slow and not multihost'"
  .venv/bin/python -m pytest -q tests -m "not slow and not multihost"
  exit 0
fi
echo "==> cargo clippy --workspace --all-targets -- -D warnings"
cargo clippy --workspace --all-targets -- -D warnings
echo "==> cargo doc --no-deps (warnings are errors)"
RUSTDOCFLAGS="-D warnings" cargo doc --no-deps --workspace
echo "==> cargo test --release"
cargo test --release --workspace
echo "==> pytest"
.venv/bin/python -m pytest -q tests
