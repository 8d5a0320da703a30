"""The fault suites, again and again, on a loaded machine (issue 18, item 4): runs pytest on the
multi-host fault tests (tests/test_multihost.py) and the single-host fault tests (an actor
killed, a learner interrupted and resumed, hostile messages, Resync), --runs times in a row,
with --busy processes spinning on the CPU beside them (or whatever else already loads the
machine: say so with --load-note). Stops at the first failing run unless --keep-going.

Records every run (passed or not, its duration and pytest's closing line) in
bench/results/fault-suite-repeat.json after each one. Root (the multi-host tests need
network namespaces).

  python3 bench/ops/fault_suite_repeat.py [--runs 10] [--busy 2] [--load-note "chaos.py beside"] [--out F]
"""

from __future__ import annotations

import argparse
import multiprocessing
import os
import subprocess
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "bench"))
from common import ROOT, write_result  # noqa: E402

SUITES = [
    "tests/test_multihost.py",
    "tests/test_train_e2e.py::test_resume_continues_versions_and_step_counters",
    "tests/test_train_e2e.py::test_training_carries_on_when_an_actor_is_killed",
    "tests/test_train_e2e.py::test_hostile_messages_during_training_are_dropped_and_counted",
    "tests/test_actor_e2e.py",
]


def spin() -> None:
    while True:
        pass


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="fault_suite_repeat.py", description=__doc__.split("\n\n")[0])
    ap.add_argument("--runs", type=int, default=10)
    ap.add_argument("--busy", type=int, default=2, help="CPU-bound processes beside the suite (default 2)")
    ap.add_argument("--load-note", default="", help="what else loads the machine, for the record")
    ap.add_argument("--keep-going", action="store_true", help="run all --runs even after a failure")
    ap.add_argument("--python", type=Path, default=ROOT / ".venv" / "bin" / "python")
    ap.add_argument("--out", type=Path, help="write here instead of bench/results/fault-suite-repeat.json")
    a = ap.parse_args(argv)
    busy = [multiprocessing.Process(target=spin, daemon=True) for _ in range(a.busy)]
    for p in busy:
        p.start()
    runs: list[dict] = []
    try:
        for i in range(a.runs):
            t0 = time.monotonic()
            load0 = os.getloadavg()[0]
            r = subprocess.run(
                [str(a.python), "-m", "pytest", "-q", "-p", "no:cacheprovider", *SUITES],
                cwd=ROOT,
                capture_output=True,
                text=True,
            )
            wall = time.monotonic() - t0
            tail = [line for line in r.stdout.splitlines() if line.strip()][-1:] or ["(no output)"]
            runs.append(
                {
                    "run": i + 1,
                    "passed": r.returncode == 0,
                    "wall_s": round(wall, 1),
                    "loadavg_1m_at_start": round(load0, 2),
                    "pytest": tail[0],
                }
            )
            if r.returncode != 0:
                runs[-1]["failures"] = [line for line in r.stdout.splitlines() if line.startswith("FAILED")][:10]
                (ROOT / "bench" / "results" / f"fault-suite-repeat-run{i + 1}.log").write_text(r.stdout[-20000:])
            print(f"run {i + 1}: {'passed' if r.returncode == 0 else 'FAILED'} in {wall:.0f} s: {tail[0]}", flush=True)
            record(a, runs)
            if r.returncode != 0 and not a.keep_going:
                break
    finally:
        for p in busy:
            p.terminate()
    return 0 if all(r["passed"] for r in runs) and len(runs) == a.runs else 1


def record(a, runs: list) -> None:
    in_a_row = 0
    for r in runs:
        in_a_row = in_a_row + 1 if r["passed"] else 0
    write_result(
        "fault-suite-repeat",
        {
            "suites": SUITES,
            "runs_asked": a.runs,
            "runs_done": len(runs),
            "passed": sum(r["passed"] for r in runs),
            "passed_in_a_row_at_end": in_a_row,
            "slowest_run_s": max(r["wall_s"] for r in runs),
            "busy_processes": a.busy,
            "load_note": a.load_note,
            "runs": runs,
        },
        notes="Each run is one pytest invocation over the suites listed; busy_processes CPU spinners ran beside it "
        "the whole time. A failing run's pytest output is kept beside this file as fault-suite-repeat-run<N>.log.",
        path=a.out,
    )


if __name__ == "__main__":
    sys.exit(main())
