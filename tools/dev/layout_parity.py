"""Behaviour parity across a refactor: the same short sync runs, the same metrics.

`record OUT` runs six short trainings (4 to 10 iterations each, seconds on 2 cores) with the current learner binary and keeps what they wrote
in OUT (outside the repo): M1 on Hopper-v5, M2 on MountainCarContinuous-v0, M3 on the one-car
roundabout (on demonstrations it records first), the recommended M2 variant's base settings on
Hopper (self-imitation, held choices, adaptive λ), the whole variant with its `[improving]` side
(πe on r_i + A_x, non-episodic, per-step choices while πi improves), and an M1 run that checkpoints, whose first
half is kept so that a later binary can resume the very same checkpoint. `check OUT` re-runs
them with the binary built now (the resume from OUT's first half, written by the old binary) and
compares metrics.jsonl, eval.json and snapshots.jsonl row by row, timing keys dropped: same seed
in sync mode gives the same run, so any difference is a change of behaviour.

    .venv/bin/python tools/dev/layout_parity.py record /work/layout-baseline
    .venv/bin/python tools/dev/layout_parity.py check /work/layout-baseline
"""

import argparse
import json
import os
import shutil
import socket
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
PYTHON = ROOT / ".venv" / "bin" / "python"
# Keys that depend on the clock or the machine's load, not on the computation.
TIMING = ("time/", "wall_s", "ingest/mb", "ingest/queue_peak_mb", "mem/", "peak_rss")
COMPARED = ("metrics.jsonl", "eval.json", "snapshots.jsonl")


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def runs(demos: Path) -> dict:
    """Each run's `train` arguments (run folder and port are added per call)."""
    short_eval = ["--set", "eval.episodes=3", "--set", "eval.every_iterations=0"]
    return {
        "m1-hopper": ["--config", "configs/hopper-m1.toml", "--total-steps", "20480", "--local-actors", "1", *short_eval],
        "m2-mountaincar": [
            "--config", "configs/mountaincar-m2.toml", "--total-steps", "20480", "--local-actors", "1",
            "--set", "snapshots.every_iterations=1", *short_eval,
        ],
        "m3-roundabout": [
            "--config", "configs/roundabout-one-m3.toml", "--total-steps", "8192", "--local-actors", "2",
            "--set", f'gail.demos="{demos}"', *short_eval,
        ],
        "m2-variant-hopper": [
            "--config", "configs/hopper-m2.toml", "--total-steps", "20480", "--local-actors", "1",
            "--set", "sil.weight=1.0", "--set", "selector.segment=32", "--set", "selector.target_exploit_share=0.5",
            *short_eval,
        ],
        # The whole variant, at a patience short enough for the progress test to switch within the
        # run: πe on r_i + A_x, non-episodic, per-step choices while πi improves.
        "m2-improving-hopper": [
            "--config", "configs/hopper-m2.toml", "--total-steps", "20480", "--local-actors", "1",
            "--variant", "recommended", "--set", "improving.patience=2", *short_eval,
        ],
        "resume-first": [
            "--config", "configs/hopper-m1.toml", "--total-steps", "8192", "--local-actors", "1",
            "--set", "checkpoint.every_iterations=2", *short_eval,
        ],
    }  # fmt: skip


def train(learner: Path, args: list, run_dir: Path, log: Path) -> None:
    cmd = [str(learner), "train", *args, "--run-dir", str(run_dir), "--listen", f"tcp/127.0.0.1:{free_port()}"]
    env = {**os.environ, "VALEX_PYTHON": str(PYTHON)}
    start = time.monotonic()
    with log.open("w") as out:
        r = subprocess.run(cmd, cwd=ROOT, env=env, stdout=out, stderr=subprocess.STDOUT, timeout=900)
    print(f"  {run_dir.name}: exit {r.returncode} in {time.monotonic() - start:.0f} s  ({' '.join(cmd[1:])})")
    if r.returncode != 0:
        sys.exit(f"{run_dir.name} failed: see {log}")


def resume(learner: Path, run_dir: Path, log: Path) -> None:
    train(learner, ["--resume", str(run_dir), "--total-steps", "16384"], run_dir, log)


def all_runs(learner: Path, out: Path, demos: Path, first_half: Path | None) -> None:
    """Runs everything into `out`; the resume continues `first_half` (a copy) or the fresh one."""
    for name, args in runs(demos).items():
        train(learner, args, out / name, out / f"{name}.log")
    source = first_half or out / "resume-first"
    shutil.copytree(source, out / "resume")
    resume(learner, out / "resume", out / "resume.log")


def untimed(value):
    if isinstance(value, dict):
        return {k: untimed(v) for k, v in value.items() if not k.startswith(TIMING)}
    if isinstance(value, list):
        return [untimed(v) for v in value]
    return value


def read(path: Path):
    if path.suffix == ".jsonl":
        return [json.loads(line) for line in path.read_text().splitlines()]
    return json.loads(path.read_text())


def compare(base: Path, new: Path) -> list:
    """The differences between two run folders' outputs, as readable lines (none: identical)."""
    problems = []
    for fname in COMPARED:
        a, b = base / fname, new / fname
        if not a.exists() and not b.exists():
            continue
        if a.exists() != b.exists():
            problems.append(f"{new.name}/{fname}: present in only one of the two runs")
            continue
        x, y = untimed(read(a)), untimed(read(b))
        if x == y:
            continue
        if isinstance(x, list) and isinstance(y, list):
            if len(x) != len(y):
                problems.append(f"{new.name}/{fname}: {len(x)} rows against {len(y)}")
            for i, (rx, ry) in enumerate(zip(x, y, strict=False)):
                keys = sorted(k for k in set(rx) | set(ry) if rx.get(k) != ry.get(k))
                if keys:
                    shown = ", ".join(f"{k}: {rx.get(k)!r} -> {ry.get(k)!r}" for k in keys[:4])
                    problems.append(f"{new.name}/{fname} row {i}: {len(keys)} keys differ ({shown})")
                    break
        else:
            problems.append(f"{new.name}/{fname}: {x!r} -> {y!r}")
    return problems


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("action", choices=["record", "check"])
    ap.add_argument("out", type=Path, help="baseline folder (outside the repo)")
    ap.add_argument("--learner", type=Path, default=ROOT / "target" / "release" / "valex-learner")
    ap.add_argument("--demo-episodes", type=int, default=20, help="record: autopilot episodes for M3")
    a = ap.parse_args()
    out = a.out.resolve()
    demos = out / "roundabout-one-demos.npz"
    if a.action == "record":
        if out.exists() and any(out.iterdir()):
            sys.exit(f"{out} is not empty: record into a new folder")
        (out / "base").mkdir(parents=True)
        rec = [str(ROOT / ".venv" / "bin" / "valex"), "record-expert", "--env", "valex/RoundaboutOneCar-v0"]
        rec += ["--episodes", str(a.demo_episodes), "--out", str(demos)]
        subprocess.run(rec, cwd=ROOT, check=True)
        all_runs(a.learner, out / "base", demos, None)
        print(f"baseline in {out / 'base'}")
        return
    check = out / f"check-{time.strftime('%Y%m%d-%H%M%S')}"
    check.mkdir(parents=True)
    all_runs(a.learner, check, demos, out / "base" / "resume-first")
    names = [*runs(demos), "resume"]
    problems = [p for name in names for p in compare(out / "base" / name, check / name)]
    for p in problems:
        print("DIFF", p)
    print(f"{len(names)} runs compared ({', '.join(names)}): " + ("identical" if not problems else "DIFFERENT"))
    sys.exit(1 if problems else 0)


if __name__ == "__main__":
    main()
