"""``valex experiment``: runs a suite (suite.py) as learner runs, one after another, so a whole
paper's worth of runs is one command that can be stopped and started again.

Each run is ``valex-learner train --config configs/<env>-<method>.toml --seed S --run-dir …``
with local actors on a free loopback port, its output in ``<run>/learner.log``. Before anything
starts, every run folder is inspected (docs/design.md §5 for the files):

- **done**: ``eval.json`` is there and its ``global_step`` reached the budget (or the run may
  stop early and its config has the same budget): skipped;
- **resume**: a complete checkpoint (``checkpoints/<8 digits>/state.json``) short of the budget,
  or at it without ``eval.json`` (the learner then only evaluates it): ``--resume``, which reloads
  it and keeps the run's own ``config.toml``;
- **restart**: a folder without a usable checkpoint: cleared and started again;
- **new**: no folder yet;
- **blocked**: an M3 run whose demonstrations file is missing (record them first).

One progress bar covers the env steps of the whole suite, with the time left at the current rate.
"""

from __future__ import annotations

import json
import os
import shlex
import shutil
import signal
import socket
import subprocess
import sys
import threading
import time
from dataclasses import dataclass
from pathlib import Path

from .suite import RunSpec, Suite, SuiteError, find_suite, learner_binary, load_suite, repo_root

LOG = "learner.log"


@dataclass
class Planned:
    run: RunSpec
    dir: Path
    status: str  # done | resume | restart | new | blocked
    steps_done: int  # env steps already trained (checkpoint or finished run)
    note: str = ""


def _json(path: Path) -> dict | None:
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError):
        return None


def latest_checkpoint(run_dir: Path) -> tuple | None:
    """``(folder, global_step)`` of the newest complete checkpoint: the learner renames a finished
    checkpoint into place (§5), so a folder with a readable state.json is complete."""
    ck = run_dir / "checkpoints"
    if not ck.is_dir():
        return None
    for d in sorted((d for d in ck.iterdir() if d.name.isdigit()), key=lambda d: int(d.name), reverse=True):
        state = _json(d / "state.json")
        if state is not None and "global_step" in state:
            return d, int(state["global_step"])
    return None


def _config_budget(run_dir: Path) -> int | None:
    from .suite import tomllib

    try:
        return int(tomllib.loads((run_dir / "config.toml").read_text())["run"]["total_steps"])
    except (OSError, ValueError, KeyError, TypeError):
        return None


def inspect(run: RunSpec, run_dir: Path, root: Path) -> Planned:
    """What to do with one run's folder (module docstring)."""
    ev = _json(run_dir / "eval.json")
    if ev is not None:
        step = int(ev.get("global_step", 0))
        if step >= run.total_steps:
            return Planned(run, run_dir, "done", run.total_steps)
        if run.stop_early and (_config_budget(run_dir) or 0) >= run.total_steps:
            return Planned(run, run_dir, "done", run.total_steps, f"stopped early at {step} (Algorithm 1)")
    if run.demos is not None:
        demos = Path(run.demos)
        if not (demos if demos.is_absolute() else root / demos).is_file():
            return Planned(
                run,
                run_dir,
                "blocked",
                0,
                f"demonstrations {run.demos} missing: record them first, as "
                f"the comment at the top of {run.preset.name} says",
            )
    ck = latest_checkpoint(run_dir)
    if ck is not None and ck[1] < run.total_steps:
        return Planned(run, run_dir, "resume", ck[1], f"from {ck[0].name} at step {ck[1]}")
    if ck is not None:
        # Killed between its final checkpoint and eval.json: the learner evaluates that checkpoint
        # instead of the run being trained again.
        return Planned(run, run_dir, "resume", ck[1], f"{ck[0].name} at step {ck[1]} lacks its evaluation")
    if run_dir.exists():
        return Planned(run, run_dir, "restart", 0, "no checkpoint")
    return Planned(run, run_dir, "new", 0)


def plan(suite: Suite, runs_dir: Path, root: Path) -> list:
    return [inspect(r, runs_dir / suite.name / r.name, root) for r in suite.runs]


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def command(p: Planned, suite: Suite, learner: Path, port: int) -> list:
    """The learner command line for a run that is not done."""
    r = p.run
    listen = ["--listen", f"tcp/127.0.0.1:{port}"]
    if p.status == "resume":
        # The run's own config.toml holds its overrides and actor count; only the budget may grow.
        return [str(learner), "train", "--resume", str(p.dir), *listen, "--total-steps", str(r.total_steps)]
    cmd = [
        str(learner),
        "train",
        "--config",
        str(r.preset),
        "--seed",
        str(r.seed),
        "--run-dir",
        str(p.dir),
        "--name",
        f"x-{suite.name}-{r.name}",
        *listen,
        "--local-actors",
        str(r.local_actors),
    ]
    if r.budget_from_suite:
        cmd += ["--total-steps", str(r.total_steps)]
    for v in r.variants:
        cmd += ["--variant", v]
    for kv in r.sets:
        cmd += ["--set", kv]
    if p.status == "restart":
        cmd.append("--overwrite")
    return cmd


def _last_step(metrics: Path) -> int:
    """``global_step`` of the last complete line of a growing metrics.jsonl (0 if none yet)."""
    try:
        with open(metrics, "rb") as f:
            f.seek(0, os.SEEK_END)
            f.seek(max(0, f.tell() - 8192))
            lines = f.read().split(b"\n")
    except OSError:
        return 0
    for line in reversed(lines):
        try:
            return int(json.loads(line)["global_step"])
        except (ValueError, KeyError, TypeError):
            continue
    return 0


def _tail(path: Path, n: int = 6) -> str:
    try:
        return "\n".join(path.read_text(errors="replace").splitlines()[-n:])
    except OSError:
        return ""


def describe(plans: list, suite: Suite, learner: Path) -> str:
    """The dry-run table: one line per run and the command each would get."""
    lines = [
        f"suite {suite.name} ({suite.path}): {len(plans)} runs"
        + (f" — {suite.description}" if suite.description else "")
    ]
    for p in plans:
        lines.append(
            f"  {p.status:8} {p.run.name:32} {p.run.env_id:28} {p.run.total_steps:>10,} steps"
            + (f"  ({p.note})" if p.note else "")
        )
        if p.status in ("new", "restart", "resume"):
            lines.append(
                "           "
                + shlex.join(command(p, suite, learner, 0)).replace("127.0.0.1:0", "127.0.0.1:<free port>")
            )
    left = sum(p.run.total_steps - p.steps_done for p in plans if p.status in ("new", "restart", "resume"))
    counts = {s: sum(p.status == s for p in plans) for s in ("done", "resume", "restart", "new", "blocked")}
    lines.append("  " + ", ".join(f"{n} {s}" for s, n in counts.items() if n) + f"; {left:,} env steps to train")
    return "\n".join(lines)


class _Progress:
    """One bar over the suite's env steps; the time left is tqdm's, at this session's rate."""

    def __init__(self, total: int, initial: int, desc: str):
        from tqdm import tqdm

        self.bar = tqdm(
            total=total,
            initial=initial,
            desc=desc,
            unit="step",
            unit_scale=True,
            dynamic_ncols=True,
            smoothing=0.05,
            mininterval=1.0 if sys.stderr.isatty() else 30.0,
        )

    def advance(self, n: int) -> None:
        if n > 0:
            self.bar.update(n)

    def label(self, text: str) -> None:
        self.bar.set_postfix_str(text, refresh=True)

    def write(self, text: str) -> None:
        self.bar.write(text, file=sys.stderr)

    def close(self) -> None:
        self.bar.close()


def _run_one(p: Planned, suite: Suite, learner: Path, root: Path, bar: _Progress) -> int:
    """Runs one learner to its end, the bar following its metrics.jsonl; returns its exit code."""
    if p.status == "restart":
        shutil.rmtree(p.dir)  # what --overwrite would do, but before learner.log is opened in it
    p.dir.mkdir(parents=True, exist_ok=True)
    cmd = command(p, suite, learner, free_port())
    env = {**os.environ}
    env.setdefault("VALEX_PYTHON", sys.executable)  # local actors run on this interpreter
    base = p.steps_done
    with open(p.dir / LOG, "a" if p.status == "resume" else "w") as log:
        log.write(
            f"# valex experiment {suite.name}: {p.status} {time.strftime('%Y-%m-%d %H:%M:%S')}\n# {shlex.join(cmd)}\n"
        )
        log.flush()
        proc = subprocess.Popen(cmd, cwd=root, env=env, stdin=subprocess.DEVNULL, stdout=log, stderr=subprocess.STDOUT)
        shown = base
        try:
            while True:
                try:
                    proc.wait(timeout=1.0)
                    break
                except subprocess.TimeoutExpired:
                    now = min(max(base, _last_step(p.dir / "metrics.jsonl")), p.run.total_steps)
                    bar.advance(now - shown)
                    shown = max(shown, now)
        except KeyboardInterrupt:
            # Ctrl-C in a terminal reached the learner too; a signal sent to this process alone did not.
            proc.send_signal(signal.SIGINT)
            try:
                proc.wait(timeout=120)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
            raise
    if proc.returncode == 0:
        bar.advance(p.run.total_steps - shown)
    return proc.returncode


def execute(plans: list, suite: Suite, learner: Path, root: Path) -> int:
    """Runs every run that is not done or blocked; 0 when all finished, 1 if any failed or is
    blocked, 130 when interrupted."""
    todo = [p for p in plans if p.status in ("new", "restart", "resume")]
    active = [p for p in plans if p.status != "blocked"]
    bar = _Progress(sum(p.run.total_steps for p in active), sum(p.steps_done for p in active), suite.name)
    failed = []
    for p in plans:
        if p.status in ("done", "blocked"):
            bar.write(f"{p.status:8} {p.run.name}" + (f": {p.note}" if p.note else ""))
    try:
        for i, p in enumerate(todo, 1):
            bar.label(f"run {i}/{len(todo)} {p.run.name}")
            bar.write(
                f"{p.status:8} {p.run.name} ({p.run.env_id}, {p.run.total_steps:,} steps"
                + (f", {p.note}" if p.note else "")
                + f") -> {p.dir / LOG}"
            )
            t0 = time.time()
            code = _run_one(p, suite, learner, root, bar)
            if code == 0:
                ev = _json(p.dir / "eval.json") or {}
                sr = ev.get("success_rate")
                bar.write(
                    f"finished {p.run.name} in {time.time() - t0:.0f} s: eval return {ev.get('mean', float('nan')):.1f}"
                    + (f", success rate {sr:.2f}" if sr is not None else "")
                )
            else:
                failed.append(p)
                bar.write(f"FAILED   {p.run.name} (exit {code}), see {p.dir / LOG}:\n{_tail(p.dir / LOG)}")
    except KeyboardInterrupt:
        bar.close()
        print(
            "interrupted: run the same command again to continue (an interrupted run resumes from its newest "
            "checkpoint)",
            file=sys.stderr,
        )
        return 130
    bar.close()
    blocked = [p for p in plans if p.status == "blocked"]
    if failed or blocked:
        print(
            f"{len(failed)} failed, {len(blocked)} blocked: " + ", ".join(p.run.name for p in failed + blocked),
            file=sys.stderr,
        )
        return 1
    print(f"suite {suite.name}: all {len(plans)} runs done in {plans[0].dir.parent}", file=sys.stderr)
    return 0


def add_parser(sub) -> None:
    ap = sub.add_parser(
        "experiment",
        help="run a suite of trainings (configs/suites/*.toml): env × method × seeds",
        description=__doc__.split("\n\n")[0],
    )
    ap.add_argument("--suite", required=True, help="suite name (configs/suites/<name>.toml) or path to a suite file")
    ap.add_argument("--dry-run", action="store_true", help="show what each run would do and its command; run nothing")
    ap.add_argument(
        "--runs-dir",
        default="runs/experiments",
        help="runs go to <runs-dir>/<suite name>/<run> (default runs/experiments)",
    )
    ap.add_argument("--local-actors", type=int, help="actors per run (default: the suite's local_actors, else 1)")
    ap.set_defaults(func=main)


def main(args) -> int:
    try:
        root = repo_root()
        suite = load_suite(find_suite(args.suite, root), root, args.local_actors)
    except SuiteError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    learner = learner_binary(root)
    plans = plan(suite, Path(args.runs_dir).resolve(), root)
    missing = (
        None
        if learner.is_file() and os.access(learner, os.X_OK)
        else (
            f"learner binary {learner} not found: build it with `cargo build --release` (scripts/setup.sh) "
            f"or point VALEX_LEARNER_BIN at it"
        )
    )
    if args.dry_run:
        print(describe(plans, suite, learner))
        if missing:
            print(f"note: {missing}")
        return 0
    if missing:
        print(f"error: {missing}", file=sys.stderr)
        return 2
    # A shell starts background jobs with SIGINT ignored, and Python then never raises
    # KeyboardInterrupt: `kill -INT` would not stop the suite (nor reach the learner).
    # SIGTERM (kill, a scheduler ending the job) stops it the same way: without this the runner
    # would die and leave its learner training on alone.
    if threading.current_thread() is threading.main_thread():
        signal.signal(signal.SIGINT, signal.default_int_handler)
        signal.signal(signal.SIGTERM, signal.default_int_handler)
    return execute(plans, suite, learner, root)
