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


def sigstop(proc, timeout: float = 60.0) -> None:
    """SIGSTOPs `proc` and returns once every thread of it has stopped. The signal wakes one
    thread to start the stop; on a loaded machine that thread may wait for a core while another,
    woken by a message, still answers it. A test that needs silence waits for the stop."""
    import signal
    import time

    proc.send_signal(signal.SIGSTOP)
    tasks = Path(f"/proc/{proc.pid}/task")
    end = time.monotonic() + timeout
    while True:
        states = [(t / "stat").read_text().rsplit(")", 1)[1].split()[0] for t in tasks.iterdir()]
        if all(s in "tT" for s in states):
            return
        if time.monotonic() > end:
            raise TimeoutError(f"process {proc.pid} did not stop within {timeout:g} s: thread states {states}")
        time.sleep(0.001)


def run_name(prefix: str) -> str:
    """Distinct per test, so concurrent runs on one host never share keys."""
    return f"{prefix}-{uuid.uuid4().hex[:8]}"


@pytest.fixture
def learner_bin() -> Path:
    if not LEARNER.exists():
        pytest.fail(f"{LEARNER} is missing: build it with `cargo build --release` (scripts/setup.sh does)")
    return LEARNER
