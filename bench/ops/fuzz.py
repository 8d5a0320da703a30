"""The recorded fuzz campaign: the same deterministic inputs (protocol/src/fuzz.rs and its mirror
valex.protocol.fuzz, seeded from tests/golden/*/*.bin) through the Rust and the Python
`decode_any`, in segments of 1M cases, both cores busy; every segment's outcome digest must be
equal on both sides.

    flock -x /work/cpu.lock .venv/bin/python bench/ops/fuzz.py [--cases 10000000] [--seed 1]

Writes bench/results/fuzz.json. Builds the Rust fuzzer first (`cargo build --release -p
valex-protocol --example fuzz`)."""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "bench"))
from common import ROOT, write_result  # noqa: E402

sys.path.insert(0, str(ROOT / "actor-py"))  # this checkout's decoder, whatever the venv installed
from valex.protocol import fuzz  # noqa: E402

SEGMENT = 1_000_000
RUST = ROOT / "target" / "release" / "examples" / "fuzz"


def rust_segment(seed: int, start: int, cases: int) -> dict:
    out = subprocess.run(
        [str(RUST), "--seed", str(seed), "--start", str(start), "--cases", str(cases)], capture_output=True, text=True
    )
    if out.returncode != 0:  # the watchdog aborts on a hang and names the case
        raise RuntimeError(f"rust fuzzer segment {start} failed ({out.returncode}): {out.stderr[-2000:]}")
    return json.loads(out.stdout)


def python_segment(seed: int, start: int, cases: int) -> dict:
    return fuzz.run(fuzz.load_corpus(fuzz.golden_dirs()), seed, start, cases)


def merge(reports: list) -> dict:
    total = {"cases": 0, "seconds": 0.0, "by_outcome": {}, "by_mutator": {}, "findings": [], "crashes": 0}
    for r in reports:
        total["cases"] += r["cases"]
        total["seconds"] += r["seconds"]
        total["crashes"] += r["crashes"]
        total["findings"] += r["findings"]
        for key in ("by_outcome", "by_mutator"):
            for k, v in r[key].items():
                total[key][k] = total[key].get(k, 0) + v
    slow = max(reports, key=lambda r: r["slowest_case"]["us"])["slowest_case"]
    total["slowest_case"] = slow
    total["inputs_per_s_per_core"] = total["cases"] / total["seconds"]
    return total


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--cases", type=int, default=10_000_000)
    ap.add_argument("--seed", type=int, default=1)
    a = ap.parse_args()
    subprocess.run(
        ["cargo", "build", "--release", "-q", "-p", "valex-protocol", "--example", "fuzz"], cwd=ROOT, check=True
    )
    segments = [(a.seed, s, min(SEGMENT, a.cases - s)) for s in range(0, a.cases, SEGMENT)]
    wall = {}
    with ProcessPoolExecutor(max_workers=2) as pool:
        for name, fn in (("rust", rust_segment), ("python", python_segment)):
            t0 = time.time()
            wall[name] = (list(pool.map(fn, *zip(*segments, strict=True))), time.time() - t0)
            print(f"{name}: {a.cases} cases in {wall[name][1]:.0f} s", flush=True)
    (rust, rust_wall), (py, py_wall) = wall["rust"], wall["python"]
    disagree = [
        r["start"]
        for r, p in zip(rust, py, strict=True)
        if (r["digest"], r["by_outcome"]) != (p["digest"], p["by_outcome"])
    ]
    corpus_files = [str(p.relative_to(ROOT)) for d in fuzz.golden_dirs() for p in sorted(d.glob("*.bin"))]
    r, p = merge(rust), merge(py)
    peak = max(rust, key=lambda s: s["max_case_heap_peak"]["bytes"])["max_case_heap_peak"]
    figures = {
        "inputs": {"rust": r["cases"], "python": p["cases"]},
        "crashes": {"rust": r["crashes"], "python": p["crashes"]},
        "findings": {"rust": r["findings"], "python": p["findings"]},
        "hang_watchdog_s": 10,
        "wall_s": {"rust": round(rust_wall, 1), "python": round(py_wall, 1)},
        "inputs_per_s_per_core": {
            "rust": round(r["inputs_per_s_per_core"]),
            "python": round(p["inputs_per_s_per_core"]),
        },
        "slowest_case_us": {"rust": r["slowest_case"], "python": p["slowest_case"]},
        "rust_max_case_heap_peak": peak,
        "segments": len(segments),
        "segments_where_decoders_disagree": disagree,
        "by_outcome": {"rust": r["by_outcome"], "python": p["by_outcome"]},
        "by_mutator": r["by_mutator"],
        "seed": a.seed,
        "mutators": list(fuzz.MUTATORS),
        "corpus": corpus_files,
    }
    notes = (
        "Deterministic structure-aware mutational fuzzing (a stable toolchain: no libFuzzer). Case i of seed s "
        "is one golden message with 1-3 mutators applied, identical bytes in Rust and Python; an outcome is ok "
        "(decoded, validated, re-encodes to the same bytes), a ProtocolError reason, or a finding (panic / "
        "uncaught exception / non-canonical acceptance). Equal per-segment digests mean both decoders gave "
        "the same outcome on every case. A case running over hang_watchdog_s aborts its segment and this script, "
        "so this file exists only if none hung; slowest_case_us is the worst case. The heap peak is generation + one decode (serde preallocates up to "
        "1 MiB per Vec from a claimed count: bounded and transient). CI runs 1M Rust cases "
        "(protocol/tests/robustness.rs), 100k Python cases and a 30k-case Rust/Python comparison "
        "(tests/test_protocol_fuzz.py)."
    )
    write_result("fuzz", figures, notes)
    if disagree or r["crashes"] or p["crashes"]:
        sys.exit(1)


if __name__ == "__main__":
    main()
