"""Shared by the benchmark scripts: the results-file format of docs/design.md §8."""

from __future__ import annotations

import datetime
import json
import os
import platform
import re
import shlex
import socket
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
# The scripts live by kind (bench/perf, bench/repro, bench/ops; developer A/B tools in tools/dev,
# the lab's probes in lab/probes) and some import another's helpers: every kind is importable
# once a script has imported this module.
for _kind in ("bench/perf", "bench/repro", "bench/ops", "tools/dev", "lab/probes"):
    if str(ROOT / _kind) not in sys.path:
        sys.path.append(str(ROOT / _kind))


def machine() -> dict:
    """CPU model, family/model numbers and AVX-512: these machines come with different CPUs, and
    "AMD EPYC" alone covers several generations."""
    cpu, family, model, flags = platform.processor() or "unknown", None, None, set()
    try:
        with open("/proc/cpuinfo") as cpuinfo:
            for line in cpuinfo:
                key, _, value = (part.strip() for part in line.partition(":"))
                if key == "model name":
                    cpu = value
                elif key == "cpu family":
                    family = int(value)
                elif key == "model":
                    model = int(value)
                elif key == "flags":
                    flags = set(value.split())
                    break
    except (OSError, ValueError):
        pass
    return {
        "nproc": os.cpu_count(),
        "cpu": cpu,
        "cpu_family": family,
        "cpu_model": model,
        "avx512": "avx512f" in flags,
        "loadavg_1m": os.getloadavg()[0],
    }


def write_result(name: str, figures: dict, notes: str = "", path: Path | None = None) -> Path:
    """Writes bench/results/<name>.json (or ``path``: a scratch file for a trial run) and prints it."""
    commit = subprocess.run(["git", "rev-parse", "HEAD"], cwd=ROOT, capture_output=True, text=True).stdout.strip()
    # Results files themselves do not make the code dirty.
    dirty = subprocess.run(
        ["git", "status", "--porcelain", "--untracked-files=no", "--", ".", ":!bench/results"],
        cwd=ROOT,
        capture_output=True,
        text=True,
    ).stdout.strip()
    out = {
        "name": name,
        "command": " ".join(shlex.quote(a) for a in [Path(sys.executable).name, *sys.argv]),
        "commit": commit + ("+dirty" if dirty else ""),
        "date": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
        "machine": machine(),
        "figures": figures,
        "notes": notes,
    }
    path = Path(path) if path else ROOT / "bench" / "results" / f"{name}.json"
    path.parent.mkdir(parents=True, exist_ok=True)
    text = dumps(out)
    path.write_text(text + "\n")
    print(text)
    return path


_NUMBERS = re.compile(r"\[\s*((?:-?[0-9.eE+]+|null)(?:,\s*(?:-?[0-9.eE+]+|null))*)\s*\]")


def dumps(obj) -> str:
    """Indented JSON with every list of plain numbers on one line (curves stay readable and small)."""
    return _NUMBERS.sub(
        lambda m: "[" + ", ".join(m.group(1).split()).replace(",,", ",") + "]", json.dumps(obj, indent=2)
    )


def free_port() -> int:
    """A free loopback TCP port for one learner's router."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def run_learner(cmd: list, run_dir: Path) -> tuple:
    """Runs one `valex-learner train` command to its end; returns ``(wall seconds, eval.json,
    metrics.jsonl rows)`` of its run folder."""
    print("+", " ".join(cmd), flush=True)
    t0 = time.time()
    subprocess.run(cmd, cwd=ROOT, check=True, stdout=subprocess.DEVNULL)
    wall = time.time() - t0
    final = json.loads((run_dir / "eval.json").read_text())
    rows = [json.loads(line) for line in (run_dir / "metrics.jsonl").read_text().splitlines()]
    return wall, final, rows
