"""deploy/'s launchers checked the way their users meet them: the systemd units verified and rated
against a staged root (deploy/systemd/check.py), the Kubernetes manifests validated against their
Kubernetes version's schemas (deploy/kubernetes/validate.py), and the manifests' pod layout run
as processes in network namespaces, driven by the manifests' own fields (deploy/kubernetes/pods.py).
Where a tool cannot exist here they skip with the reason; under CI (root, scripts/test.sh
installs the tools) a missing tool is a failure instead."""

import copy
import os
import subprocess
import sys

import pytest
from conftest import ROOT

sys.path.insert(0, str(ROOT / "deploy" / "systemd"))
sys.path.insert(0, str(ROOT / "deploy" / "kubernetes"))
sys.path.insert(0, str(ROOT / "deploy" / "multihost"))
import books  # noqa: E402
import check as units  # noqa: E402
import netns  # noqa: E402
import validate  # noqa: E402

ACTOR_BIN = ROOT / ".venv" / "bin" / "valex-actor"
IN_CI = bool(os.environ.get("CI"))


def unavailable(reason):
    """Skips with the reason, except under CI, which must have every tool these tests need."""
    if reason:
        (pytest.fail if IN_CI else pytest.skip)(reason)


def test_every_unit_verifies_without_a_word_and_rates_ok(learner_bin):
    unavailable(units.why_not())
    result = units.check(learner_bin, ACTOR_BIN)
    assert set(result) == {
        "valex-actor@0.service",
        "valex-learner.service",
        "valex-router.service",
        "valex-serve-env@0.service",
    }
    assert units.failures(result) == [], result


def test_a_unit_whose_program_is_not_installed_fails_verification(tmp_path, learner_bin):
    unavailable(units.why_not())
    units.stage(tmp_path, learner_bin, ACTOR_BIN)
    (tmp_path / "opt/valex/.venv/bin/valex-actor").unlink()
    r = units.check_unit(tmp_path, "valex-actor@0.service")
    assert "/opt/valex/.venv/bin/valex-actor is not executable" in r["verify_output"], r


def test_every_manifest_passes_strict_schema_validation():
    unavailable(None if validate.tool() else "kubernetes-validate is not installed (scripts/setup.sh)")
    result = validate.validate()
    assert set(result) == {"actors.yaml", "learner.yaml", "network-policy.yaml", "router.yaml"}
    assert all(r["valid"] for r in result.values()), result


def test_a_misspelt_manifest_field_fails_strict_validation(tmp_path):
    unavailable(None if validate.tool() else "kubernetes-validate is not installed (scripts/setup.sh)")
    bad = tmp_path / "router.yaml"
    # Without --strict this passes: Kubernetes would ignore the field and mount the Secret writable.
    bad.write_text((ROOT / "deploy/kubernetes/router.yaml").read_text().replace("readOnly:", "readonly:"))
    (r,) = validate.validate(paths=[bad]).values()
    assert not r["valid"] and "'readonly' was unexpected" in r["output"], r


def test_every_pod_runs_unprivileged_with_limits_behind_a_network_policy():
    pods = pods_module()
    docs = pods.load()
    workloads = [d for d in docs if d["kind"] in ("Deployment", "StatefulSet")]
    policies = [d for d in docs if d["kind"] == "NetworkPolicy"]
    assert {w["metadata"]["name"] for w in workloads} == {
        "valex-router",
        "valex-learner",
        "valex-actor-0",
        "valex-actor-1",
    }
    for w in workloads:
        name, spec = w["metadata"]["name"], w["spec"]["template"]["spec"]
        for c in spec["containers"]:
            sc = c["securityContext"]
            assert sc["runAsNonRoot"] and sc["runAsUser"] != 0 and not sc["allowPrivilegeEscalation"], name
            assert sc["readOnlyRootFilesystem"] and sc["capabilities"]["drop"] == ["ALL"], name
            assert sc["seccompProfile"]["type"] == "RuntimeDefault", name
            assert {"cpu", "memory"} <= set(c["resources"]["limits"]), name
            assert not c["image"].endswith(":latest") and ":" in c["image"], c["image"]
        # Some policy selects the pod, so what it does not allow is denied.
        labels = w["spec"]["template"]["metadata"]["labels"]
        selected = [
            p
            for p in policies
            if all(labels.get(k) == v for k, v in p["spec"]["podSelector"].get("matchLabels", {}).items())
            and all(labels.get(e["key"]) in e["values"] for e in p["spec"]["podSelector"].get("matchExpressions", []))
        ]
        assert selected and all({"Ingress", "Egress"} <= set(p["spec"]["policyTypes"]) for p in selected), name
    dockerfile = (ROOT / "deploy/kubernetes/Dockerfile").read_text()
    (user,) = [line.split()[1] for line in dockerfile.splitlines() if line.startswith("USER ")]
    assert user.split(":")[0] not in ("0", "root"), user


def test_every_pod_holds_its_own_key_only(tmp_path):
    """An actor pod sees ca.pem and its own key pair, never another actor's, the learner's or the
    router's (one StatefulSet per actor, each with its Secret); actors.yaml is actors.py's output."""
    pods = pods_module()
    sys.path.insert(0, str(ROOT / "deploy" / "kubernetes"))
    import actors

    assert (ROOT / "deploy/kubernetes/actors.yaml").read_text() == actors.render(2), "re-run actors.py 2"
    secrets = tmp_path / "secrets"
    cmd = ["bash", str(ROOT / "deploy/kubernetes/make-secrets.sh"), "--files-only", "r", "2", str(secrets)]
    subprocess.run(cmd, check=True, capture_output=True)
    seen = {}
    for pod in pods.pods(pods.load()):
        mounted = pods.volume_source(pod, "certs", secrets, tmp_path / "claims", tmp_path / "stage")
        seen[pod.env().get("ID", pod.name.rsplit("-", 2)[0])] = sorted(f.name for f in mounted.iterdir())
    for i in range(2):
        assert seen[f"valex-actor-{i}"] == ["ca.pem", f"valex-actor-{i}.key", f"valex-actor-{i}.pem"], seen
    assert seen["valex-learner"] == ["ca.pem", "learner.key", "learner.pem"], seen
    assert seen["valex-router"] == ["ca.pem", "router.key", "router.pem"], seen


def test_every_unit_has_memory_and_task_limits():
    for unit in sorted((ROOT / "deploy/systemd").glob("valex-*.service")):
        text = unit.read_text()
        assert "\nMemoryMax=" in text and "\nTasksMax=" in text, unit.name


# A short run of the manifests' preset (configs/hopper-m1.toml): two iterations of 2048 steps.
STEPS = 4096
SHORT = {"valex-learner": {"TRAIN_ARGS": f"--total-steps {STEPS} --set eval.episodes=1"}}


def pods_module():
    try:
        import pods
    except ImportError as e:
        unavailable(f"{e} (PyYAML comes with kubernetes-validate: scripts/setup.sh)")
    return pods


@pytest.fixture
def image_bin(tmp_path, learner_bin):
    """The image's PATH: its two programs."""
    unavailable(netns.available())
    bindir = tmp_path / "image-bin"
    bindir.mkdir()
    (bindir / "valex-learner").symlink_to(learner_bin)
    (bindir / "valex-actor").symlink_to(ACTOR_BIN)
    return bindir


def test_the_manifests_pod_layout_trains_with_every_actor_in_every_batch(image_bin, tmp_path):
    pods = pods_module()
    layout, learner, run_dir = pods.run_layout(tmp_path / "cluster", image_bin, overrides=SHORT)
    actors = [p.env()["ID"] for p in layout.pod("valex-actor-")]
    assert actors == ["valex-actor-0", "valex-actor-1"]
    assert learner.env()["ACTORS"] == str(len(actors)), "learner.yaml's ACTORS must equal the actors of actors.yaml"
    rows, batches, problems = books.audit(run_dir, actors)
    assert not problems, problems
    assert rows[-1]["global_step"] == STEPS
    assert all(sorted(ch["actor"] for ch in b["chunks"]) == actors for b in batches), batches


def test_a_wrong_port_in_a_manifest_fails_the_layout(image_bin, tmp_path):
    pods = pods_module()
    docs = copy.deepcopy(pods.load())
    (router,) = [d for d in docs if d["kind"] == "Deployment" and d["metadata"]["name"] == "valex-router"]
    container = router["spec"]["template"]["spec"]["containers"][0]
    container["command"] = [a.replace(":7447", ":7448") for a in container["command"]]
    with pytest.raises(pods.PodFailed, match="pod valex-learner-.* exited"):
        pods.run_layout(tmp_path / "cluster", image_bin, docs=docs, overrides=SHORT, timeout=120)
