import os
import socket
import uuid
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
GOLDEN = ROOT / "tests" / "golden"


# Markers, so the inner loop can leave out what takes longest (`scripts/test.sh --quick`:
# -m "not slow and not multihost"); CI runs everything. Set here by file, so a new test in one of
# these files is marked without anyone remembering to.
SLOW = {
    "test_train_e2e.py",
    "test_train_m2_e2e.py",
    "test_train_m3_e2e.py",
    "test_train_poison.py",
    "test_envpool.py",
    "test_protocol_fuzz.py",
    "test_actor_e2e.py",
}
MULTIHOST = {"test_multihost.py"}


def pytest_configure(config):
    config.addinivalue_line("markers", "slow: trains or fuzzes end to end (seconds each)")
    config.addinivalue_line("markers", "multihost: network namespaces and routers (root only)")


def pytest_collection_modifyitems(items):
    for item in items:
        name = item.path.name
        if name in SLOW:
            item.add_marker(pytest.mark.slow)
        # The launchers' pod layout runs in network namespaces, as the multi-host harness does.
        if name in MULTIHOST or (name == "test_launchers.py" and "layout" in item.name):
            item.add_marker(pytest.mark.multihost)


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
