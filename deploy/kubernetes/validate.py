#!/usr/bin/env python3
"""Offline schema validation of every manifest here against one Kubernetes version's OpenAPI
schemas, with kubernetes-validate (PyPI; in .venv through actor-py's test extra): --strict also
refuses fields the schema does not know, so a misspelt key fails rather than being ignored.

  deploy/kubernetes/validate.py [--k8s-version 1.33.0]

Prints {file: {valid, output}} as JSON; exits 1 if a manifest is invalid.
"""

from __future__ import annotations

import argparse
import json
import shutil
import subprocess
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
K8S_VERSION = "1.33.0"  # the version the manifests are written for (deploy/README.md)


def tool() -> str | None:
    """kubernetes-validate next to this Python (the .venv), else on PATH."""
    beside = Path(sys.executable).parent / "kubernetes-validate"
    return str(beside) if beside.exists() else shutil.which("kubernetes-validate")


def validate(version: str = K8S_VERSION, paths=None) -> dict:
    exe = tool()
    if exe is None:
        raise RuntimeError("kubernetes-validate is not installed (pip install kubernetes-validate; scripts/setup.sh)")
    out = {}
    for p in paths or sorted(HERE.glob("*.yaml")):
        r = subprocess.run([exe, "--strict", "-k", version, str(p)], capture_output=True, text=True)
        out[Path(p).name] = {"valid": r.returncode == 0, "output": (r.stdout + r.stderr).strip()}
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="validate.py", description=__doc__.split("\n\n")[0])
    ap.add_argument("--k8s-version", default=K8S_VERSION)
    a = ap.parse_args(argv)
    result = validate(a.k8s_version)
    print(json.dumps(result, indent=2))
    return 0 if all(r["valid"] for r in result.values()) else 1


if __name__ == "__main__":
    sys.exit(main())
