"""deploy/: the test CA script, the zenoh config generator, and the errors a missing certificate
gives. No root needed (the faults on real links are tests/test_multihost.py)."""

import json
import os
import subprocess
import sys

import pytest
from conftest import ROOT, free_port

MAKE_CERTS = ROOT / "deploy" / "certs" / "make-certs.sh"
MAKE_CONFIG = ROOT / "deploy" / "zenoh" / "make-config.py"
PYTHON = ROOT / ".venv" / "bin" / "python"


@pytest.fixture
def certs(tmp_path):
    out = tmp_path / "certs"
    subprocess.run(
        ["bash", MAKE_CERTS, out, "router=router,IP:10.0.0.5", "learner=learner", "actor=a0", "actor=a1"],
        check=True,
        capture_output=True,
    )
    return out


def openssl(*args):
    return subprocess.run(["openssl", *map(str, args)], capture_output=True, text=True, check=True).stdout


def config(*args):
    text = subprocess.run(
        [sys.executable, MAKE_CONFIG, *map(str, args)], capture_output=True, text=True, check=True
    ).stdout
    return json.loads("\n".join(line for line in text.splitlines() if not line.startswith("//")))


def test_each_certificate_names_its_participant_and_chains_to_the_ca(certs):
    for name in ("router", "learner", "a0", "a1"):
        assert f"CN = {name}" in openssl("x509", "-in", certs / f"{name}.pem", "-noout", "-subject")
        assert openssl("verify", "-CAfile", certs / "ca.pem", certs / f"{name}.pem").strip().endswith("OK")
    assert "IP Address:10.0.0.5" in openssl("x509", "-in", certs / "router.pem", "-noout", "-ext", "subjectAltName")
    r = subprocess.run(["bash", MAKE_CERTS, certs, "actor=a/b"], capture_output=True, text=True)
    assert r.returncode == 2 and "A-Z a-z 0-9" in r.stderr  # a name that would inject a key chunk


def test_the_acl_denies_by_default_and_binds_each_actor_to_its_own_keys(certs):
    acl = config(
        "router", "--certs", certs, "--name", "router", "--run", "r", "--actors", "a0", "a1", "--learner", "learner"
    )["access_control"]
    assert acl["enabled"] and acl["default_permission"] == "deny"
    rules = {r["id"]: r for r in acl["rules"]}
    subjects = {s["id"]: s["cert_common_names"] for s in acl["subjects"]}
    puts = {}
    for policy in acl["policies"]:
        (subject,) = policy["subjects"]
        for rule in (rules[i] for i in policy["rules"]):
            if rule["flows"] == ["ingress"] and "put" in rule["messages"]:
                puts.setdefault(tuple(subjects[subject]), set()).update(rule["key_exprs"])
    assert puts == {
        ("a0",): {"valex/r/hello/a0", "valex/r/rollout/a0", "valex/r/episode/a0"},
        ("a1",): {"valex/r/hello/a1", "valex/r/rollout/a1", "valex/r/episode/a1"},
        ("learner",): {"valex/r/weights", "valex/r/control"},
    }
    tokens = [
        k
        for r in acl["rules"]
        if r["flows"] == ["ingress"] and "liveliness_token" in r["messages"]
        for k in r["key_exprs"]
    ]
    assert sorted(tokens) == ["valex/r/alive/a0", "valex/r/alive/a1", "valex/r/learner"]
    tls = config("client", "--certs", certs, "--name", "a0")["transport"]["link"]["tls"]
    assert tls["enable_mtls"] and tls["connect_certificate"].endswith("a0.pem") and "listen_certificate" not in tls


def test_the_generator_refuses_what_it_cannot_bind(certs, tmp_path):
    r = subprocess.run(
        [sys.executable, MAKE_CONFIG, "client", "--certs", certs, "--name", "a9"], capture_output=True, text=True
    )
    assert r.returncode == 1 and str(certs / "a9.pem") in r.stderr
    r = subprocess.run(
        [
            sys.executable,
            MAKE_CONFIG,
            "router",
            "--certs",
            certs,
            "--name",
            "router",
            "--run",
            "r",
            "--actors",
            "a0",
            "a0",
        ],
        capture_output=True,
        text=True,
    )
    assert r.returncode == 2 and "twice" in r.stderr


def test_a_missing_certificate_is_named_by_the_learner_and_the_actor(certs, tmp_path, learner_bin):
    (certs / "a0.key").unlink()
    (certs / "router.pem").unlink()
    router_cfg = tmp_path / "router.json5"
    router_cfg.write_text(
        json.dumps({"transport": {"link": {"tls": {"listen_certificate": str(certs / "router.pem")}}}})
    )
    r = subprocess.run(
        [learner_bin, "router", "--zenoh-config", router_cfg, "--listen", f"tls/127.0.0.1:{free_port()}"],
        capture_output=True,
        text=True,
        timeout=30,
    )
    assert r.returncode == 1 and str(certs / "router.pem") in r.stderr, r.stderr
    actor_cfg = tmp_path / "a0.json5"
    actor_cfg.write_text(json.dumps({"transport": {"link": {"tls": {"connect_private_key": str(certs / "a0.key")}}}}))
    r = subprocess.run(
        [
            PYTHON,
            "-m",
            "valex.actor",
            "--env",
            "MountainCarContinuous-v0",
            "--zenoh-config",
            actor_cfg,
            "--connect",
            f"tls/127.0.0.1:{free_port()}",
            "--timeout",
            "30",
        ],
        capture_output=True,
        text=True,
        timeout=60,
        env={**os.environ, "PYTHONPATH": str(ROOT / "actor-py")},
    )
    assert r.returncode == 1 and str(certs / "a0.key") in r.stderr, r.stderr
