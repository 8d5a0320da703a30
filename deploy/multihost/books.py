"""The audit of a run's books after faults (tests/test_multihost.py, bench/ops/chaos.py): what
`runs/<name>/metrics.jsonl`, `batches.jsonl` and the checkpoints must agree on however often
actors, links and the learner failed."""

from __future__ import annotations

import json
from pathlib import Path


def jsonl(path: Path) -> list:
    return [json.loads(line) for line in path.read_text().splitlines()] if path.exists() else []


def audit(run_dir: Path, actors) -> tuple:
    """Returns ``(metrics rows, batches, problems)``; ``problems`` is empty when global_step is the
    sum of the steps of the chunks trained on, each version is trained once, in order, on chunks
    made under it, at most one per actor (and only from ``actors``), and the checkpoints move
    forward and agree with the metrics. Each problem names the check and the row that broke it."""
    rows, batches = jsonl(run_dir / "metrics.jsonl"), jsonl(run_dir / "batches.jsonl")
    problems = []
    if not rows or [r["iteration"] for r in rows] != list(range(1, len(rows) + 1)):
        problems.append(f"iterations: metrics rows are not 1..n: {[r['iteration'] for r in rows][:20]}")
    if [b["iteration"] for b in batches] != [r["iteration"] for r in rows]:
        problems.append(f"batches: {len(batches)} rows do not match the {len(rows)} metrics rows")
    if [b["policy_version"] for b in batches] != list(range(len(batches))):
        problems.append("versions: batches are not versions 0..n-1 in order")
    step, trained = 0, set()
    for r, b in zip(rows, batches, strict=False):
        step += sum(ch["steps"] for ch in b["chunks"])
        if r["global_step"] != step:
            problems.append(
                f"global_step: iteration {r['iteration']} says {r['global_step']}, its chunks sum to {step}"
            )
        for ch in b["chunks"]:
            if ch["version"] != b["policy_version"] or ch["actor"] not in actors:
                problems.append(f"chunk: {ch} in the batch of version {b['policy_version']}")
            if (ch["actor"], ch["version"]) in trained:
                problems.append(f"trained twice: {ch}")
            trained.add((ch["actor"], ch["version"]))
    folder = run_dir / "checkpoints"
    # Only complete checkpoints: a write interrupted by a kill leaves a `.tmp-*` folder.
    done = sorted(d for d in folder.iterdir() if d.name.isdigit()) if folder.exists() else []
    states = [json.loads((d / "state.json").read_text()) for d in done]
    if not states or [s["iteration"] for s in states] != sorted({s["iteration"] for s in states}):
        problems.append(f"checkpoints: not strictly increasing: {[s['iteration'] for s in states]}")
    for s in states:
        if (
            s["iteration"] > len(rows)
            or s["global_step"] != rows[s["iteration"] - 1]["global_step"]
            or s["version"] != s["iteration"]
        ):
            problems.append(
                f"checkpoint {s['iteration']}: step {s['global_step']}, version {s['version']} "
                "disagree with the metrics"
            )
    return rows, batches, problems
