"""Every check of deploy/'s launchers in one results file, bench/results/deploy-checks.json:
the systemd units (`systemd-analyze verify` output and offline security exposure, against a
staged root: deploy/systemd/check.py), the Kubernetes manifests (kubernetes-validate --strict:
deploy/kubernetes/validate.py), the manifests' pod layout trained in network namespaces
(deploy/kubernetes/pods.py), and the image (deploy/kubernetes/build-image.sh: built and its
entry points run, or the commands and errors that stopped it). Root.

  python3 bench/ops/deploy_checks.py [--no-image] [--steps 4096]
"""

from __future__ import annotations

import argparse
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "bench"))
from common import ROOT, write_result  # noqa: E402

for sub in ("systemd", "kubernetes", "multihost"):
    sys.path.insert(0, str(ROOT / "deploy" / sub))
import books  # noqa: E402
import check as unit_check  # noqa: E402
import pods  # noqa: E402
import validate  # noqa: E402

LEARNER = ROOT / "target/release/valex-learner"
ACTOR = ROOT / ".venv/bin/valex-actor"


def pod_layout(steps: int) -> dict:
    with tempfile.TemporaryDirectory(prefix="valex-pods-") as tmp:
        bindir = Path(tmp) / "image-bin"
        bindir.mkdir()
        (bindir / "valex-learner").symlink_to(LEARNER)
        (bindir / "valex-actor").symlink_to(ACTOR)
        t0 = time.time()
        layout, learner, run_dir = pods.run_layout(
            Path(tmp) / "cluster",
            bindir,
            overrides={"valex-learner": {"TRAIN_ARGS": f"--total-steps {steps} --set eval.episodes=1"}},
        )
        actors = [p.name for p in layout.pod("valex-actor-")]
        rows, batches, problems = books.audit(run_dir, actors)
        return {
            "steps": rows[-1]["global_step"],
            "wall_s": round(time.time() - t0, 1),
            "pods": [p.name for p in layout.pods],
            "learner_argv": learner.argv({**learner.env(), **layout.overrides["valex-learner"]}),
            "batches_with_every_actor": sum(sorted(c["actor"] for c in b["chunks"]) == actors for b in batches),
            "iterations": len(rows),
            "books_problems": problems,
        }


def image(work: Path) -> dict:
    """Runs build-image.sh; on failure keeps the command, its exit code and the end of its output."""
    cmd = ["bash", str(ROOT / "deploy/kubernetes/build-image.sh"), str(work)]
    t0 = time.time()
    r = subprocess.run(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    out = r.stdout.strip().splitlines()
    return {
        "built_and_ran": r.returncode == 0,
        "command": "deploy/kubernetes/build-image.sh WORK_DIR",
        "exit": r.returncode,
        "wall_s": round(time.time() - t0, 1),
        "builder": {t: shutil.which(t) for t in ("buildah", "podman", "mmdebstrap")},
        "output_tail": out[-25:],
    }


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="deploy_checks.py", description=__doc__.split("\n\n")[0])
    ap.add_argument("--steps", type=int, default=4096, help="training budget of the pod layout")
    ap.add_argument("--no-image", action="store_true", help="skip the image build (recorded as not attempted)")
    ap.add_argument("--image-work", type=Path, help="build-image.sh's folder (default: a temporary one, deleted)")
    ap.add_argument("--out", type=Path)
    a = ap.parse_args(argv)
    why = unit_check.why_not()
    if why:
        print(f"error: {why}", file=sys.stderr)
        return 1
    units = unit_check.check(LEARNER, ACTOR)
    manifests = {
        name: {"valid": r["valid"], "output": r["output"], "k8s_version": validate.K8S_VERSION}
        for name, r in validate.validate().items()
    }
    layout = pod_layout(a.steps)
    if a.no_image:
        img = {"built_and_ran": False, "reason": "not attempted (--no-image)"}
    else:
        work = a.image_work or Path(tempfile.mkdtemp(prefix="valex-image-"))
        try:
            img = image(work)
        finally:
            if not a.image_work:
                shutil.rmtree(work, ignore_errors=True)
    figures = {
        "units": units,
        "manifests": manifests,
        "pod_layout_trained": layout["steps"],
        "pod_layout": layout,
        "image": img,
    }
    ok = (
        not unit_check.failures(units)
        and all(m["valid"] for m in manifests.values())
        and layout["steps"] == a.steps
        and not layout["books_problems"]
    )
    write_result(
        "deploy-checks",
        figures,
        notes="units: systemd-analyze verify / security --offline=true --root on a root staged by "
        "deploy/systemd/install.sh --root (+ the distribution's units, the real programs at "
        "/opt/valex); exposure 0-10, OK <= 4.9. manifests: kubernetes-validate --strict for "
        f"Kubernetes {validate.K8S_VERSION}. pod_layout_trained: global_step of the manifests' layout "
        "(router, learner, 2 actors in network namespaces, TLS + ACL, mounts and args from the YAML).",
        path=a.out,
    )
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
