#!/usr/bin/env python3
"""Checks the units here as systemd loads them on a host where they are installed: stages a root
with deploy/systemd/install.sh --root, the distribution's own units (for the targets the units
name) and the programs their ExecStart= lines run at /opt/valex, then runs
`systemd-analyze verify --root` (must print nothing) and `systemd-analyze security --offline=true
--root` (the overall exposure, 0 = locked down .. 10 = unprotected) on every unit.

  deploy/systemd/check.py [--learner-bin PATH] [--actor-bin PATH] [--max-exposure 4.9]

Prints one JSON object {unit: {verify_output, exposure, rating}}; exits 1 if a unit fails.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

HERE = Path(__file__).resolve().parent
ROOT = HERE.parents[1]
# A template is checked through one instance of it, as systemctl would start it.
UNITS = [p.name.replace("@.", "@0.") for p in sorted(HERE.glob("*.service"))]
OK = 4.9  # systemd-analyze's "OK" band ends here; above it is "MEDIUM"
# The distribution's units (sysinit.target, network-online.target, ...) the staged root needs.
DISTRO_UNITS = Path("/usr/lib/systemd/system")
EXPOSURE = re.compile(r"Overall exposure level for \S+: ([0-9.]+) (\S+)")


def why_not() -> str | None:
    """Why the units cannot be checked here, or None."""
    if shutil.which("systemd-analyze") is None:
        return "systemd-analyze is not on PATH (Debian package systemd)"
    if not DISTRO_UNITS.is_dir():
        return f"{DISTRO_UNITS} is missing (Debian package systemd)"
    return None


def place(src: Path, dst: Path) -> None:
    """The program at its installed path: a hard link where possible (the learner is large)."""
    dst.parent.mkdir(parents=True, exist_ok=True)
    try:
        os.link(src, dst)
    except OSError:
        shutil.copy2(src, dst)


def stage(root: Path, learner_bin: Path, actor_bin: Path) -> None:
    subprocess.run(["bash", str(HERE / "install.sh"), "--root", str(root)], check=True, capture_output=True)
    shutil.copytree(DISTRO_UNITS, root / "usr/lib/systemd/system", symlinks=True)
    place(learner_bin, root / "opt/valex/target/release/valex-learner")
    place(actor_bin, root / "opt/valex/.venv/bin/valex-actor")
    place(actor_bin.with_name("valex"), root / "opt/valex/.venv/bin/valex")  # serve-env


def analyze(root: Path, *args: str) -> subprocess.CompletedProcess:
    # The cwd matters: verify also looks for a unit's file name in it.
    return subprocess.run(
        ["systemd-analyze", *args, f"--root={root}"], capture_output=True, text=True, cwd=root, timeout=120
    )


def check_unit(root: Path, unit: str) -> dict:
    v = analyze(root, "verify", f"/etc/systemd/system/{unit}")
    s = analyze(root, "security", "--offline=true", unit)
    m = EXPOSURE.search(s.stdout)
    if not m:
        raise RuntimeError(f"systemd-analyze security {unit}: no overall exposure in:\n{s.stdout}{s.stderr}")
    return {
        "verify_output": (v.stdout + v.stderr).strip(),
        "verify_exit": v.returncode,
        "exposure": float(m.group(1)),
        "rating": m.group(2),
    }


def check(learner_bin: Path, actor_bin: Path) -> dict:
    with tempfile.TemporaryDirectory(prefix="valex-units-") as tmp:
        root = Path(tmp)
        stage(root, learner_bin, actor_bin)
        return {unit: check_unit(root, unit) for unit in UNITS}


def failures(units: dict, max_exposure: float = OK) -> list:
    bad = []
    for unit, r in units.items():
        if r["verify_output"] or r["verify_exit"]:
            bad.append(f"{unit}: systemd-analyze verify exited {r['verify_exit']}: {r['verify_output']}")
        if r["exposure"] > max_exposure:
            bad.append(f"{unit}: exposure {r['exposure']} > {max_exposure}")
    return bad


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="check.py", description=__doc__.split("\n\n")[0])
    ap.add_argument("--learner-bin", type=Path, default=ROOT / "target/release/valex-learner")
    ap.add_argument("--actor-bin", type=Path, default=ROOT / ".venv/bin/valex-actor")
    ap.add_argument("--max-exposure", type=float, default=OK)
    a = ap.parse_args(argv)
    reason = why_not()
    if reason:
        print(f"error: {reason}", file=sys.stderr)
        return 1
    units = check(a.learner_bin, a.actor_bin)
    print(json.dumps(units, indent=2))
    bad = failures(units, a.max_exposure)
    for line in bad:
        print(f"error: {line}", file=sys.stderr)
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
