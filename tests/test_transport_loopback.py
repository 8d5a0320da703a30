"""A Rust zenoh session in router mode on a free loopback port and a Python client exchange a
Hello, a Rollout (echoed back byte-for-byte: Rust decoded and re-encoded every field) and a
Weights message derived from them (every field checked here), by publication and by query."""

import subprocess

import pytest
from conftest import free_port, run_name

from valex import probe


def test_rust_router_and_python_client_exchange_rollout_and_weights(learner_bin):
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    run = run_name("loopback")
    learner = subprocess.Popen(
        [str(learner_bin), "probe", "--listen", endpoint, "--run", run, "--timeout", "20"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        probe.run([endpoint], run, "loopback-actor", timeout_s=20)
        out, err = learner.communicate(timeout=20)
    finally:
        learner.kill()
    assert learner.returncode == 0, err
    assert "Hello from loopback-actor" in out and "T=8 K=2, 2 episode ends" in out, out


def test_probe_without_learner_fails_with_a_clear_error():
    with pytest.raises(ConnectionError, match="cannot reach a learner or router at"):
        probe.run([f"tcp/127.0.0.1:{free_port()}"], run_name("nobody"), "a", timeout_s=1.5)


def test_learner_refuses_a_bad_run_name(learner_bin):
    r = subprocess.run(
        [str(learner_bin), "probe", "--run", "a/*", "--listen", f"tcp/127.0.0.1:{free_port()}"],
        capture_output=True,
        text=True,
        timeout=20,
    )
    assert r.returncode == 1 and "must be 1-128 characters" in r.stderr, r.stderr
