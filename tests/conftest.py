import os
import socket
import uuid
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
GOLDEN = ROOT / "tests" / "golden"


@pytest.fixture
def golden_dir() -> Path:
    return GOLDEN


LEARNER = Path(os.environ.get("VALEX_LEARNER_BIN", ROOT / "target" / "release" / "valex-learner"))


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def run_name(prefix: str) -> str:
    """Distinct per test, so concurrent runs on one host never share keys."""
    return f"{prefix}-{uuid.uuid4().hex[:8]}"


@pytest.fixture
def learner_bin() -> Path:
    if not LEARNER.exists():
        pytest.fail(f"{LEARNER} is missing: build it with `cargo build --release` (scripts/setup.sh does)")
    return LEARNER
