"""Learner ingest under load: `valex-learner ingest` (the run's receive path — zenoh, decode,
validate, bounded per-actor queue, chunk checks — without training) fed by
`learner/examples/loadgen.rs` over loopback TCP at full speed, on this one machine.

    flock -x /work/cpu.lock .venv/bin/python bench/perf/ingest.py

Phases: valid chunks only (transitions/s, no loss: every sent chunk must be counted); the same
with half the messages invalid (every kind of fault, counted by reason); and a flood while the
learner does not drain its queue for a while, as during a long update (peak RSS, drops).
Peak RSS is VmHWM of /proc/<learner pid>/status. Writes bench/results/ingest.json."""

from __future__ import annotations

import json
import os
import statistics
import subprocess
import sys
import threading
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "bench"))
from common import ROOT, free_port, write_result  # noqa: E402

LEARNER = ROOT / "target" / "release" / "valex-learner"
LOADGEN = ROOT / "target" / "release" / "examples" / "loadgen"
TICK = 1.0 / 100  # /proc/<pid>/stat counts CPU time in clock ticks (USER_HZ)


def proc(pid: int) -> dict:
    status = Path(f"/proc/{pid}/status").read_text()
    kb = {ln.split(":")[0]: int(ln.split()[1]) for ln in status.splitlines() if ln.startswith(("VmRSS", "VmHWM"))}
    stat = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return {"rss_mb": kb["VmRSS"] / 1024, "hwm_mb": kb["VmHWM"] / 1024, "cpu_s": (int(stat[11]) + int(stat[12])) * TICK}


def phase(name: str, seconds: float, stall: float = 0.0, env: dict | None = None, **load) -> dict:
    """One learner (`ingest`) and one load generator; the learner's per-second lines, its last
    /proc sample, and what the generator sent."""
    port, run = free_port(), f"bench-{name}"
    sink = subprocess.Popen(
        [
            str(LEARNER),
            "ingest",
            "--listen",
            f"tcp/127.0.0.1:{port}",
            "--run",
            run,
            "--duration",
            str(seconds + stall + 4),
            "--stall",
            str(stall),
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.DEVNULL,
        text=True,
        env={**os.environ, **(env or {})},
    )
    samples, lines = [], []
    reader = threading.Thread(target=lambda: lines.extend(json.loads(ln) for ln in sink.stdout), daemon=True)
    reader.start()
    time.sleep(1.0)
    idle = proc(sink.pid)
    args = [str(LOADGEN), "--connect", f"tcp/127.0.0.1:{port}", "--run", run, "--seconds", str(seconds)]
    for k, v in load.items():
        args += [f"--{k.replace('_', '-')}", str(v)]
    print("+", " ".join(args), flush=True)
    gen = subprocess.Popen(args, stdout=subprocess.PIPE, text=True)
    while sink.poll() is None:
        try:
            samples.append(proc(sink.pid))
        except (FileNotFoundError, ProcessLookupError, KeyError):
            break
        time.sleep(0.25)
    sent = json.loads(gen.communicate()[0])
    sink.wait()
    reader.join()
    return {"lines": lines, "idle": idle, "last": samples[-1], "sent": sent}


def steady_rate(lines: list, key: str) -> float:
    """Median per-second increase of `key` over the seconds in which it grew, first and last
    (partial) ones left out."""
    deltas = [b[key] - a[key] for a, b in zip(lines, lines[1:], strict=False) if b[key] > a[key]]
    inner = deltas[1:-1] or deltas
    return statistics.median(inner) / (lines[1]["t"] - lines[0]["t"]) if inner else 0.0


def summary(p: dict) -> dict:
    end, sent = p["lines"][-1], p["sent"]
    invalid = {k.removeprefix("ingest/invalid_"): v for k, v in end.items() if k.startswith("ingest/invalid_")}
    return {
        "sent_transitions": sent["valid_transitions"],
        "received_transitions": end["transitions"],
        "sent_messages": sent["sent"],
        "sent_mb_per_s": round(sent["sent_mb_per_s"], 1),
        "invalid_by_reason": invalid,
        "invalid": end["ingest/invalid"],
        "refused": end["ingest/refused"],
        "dropped_overflow": end["ingest/dropped_overflow"],
        "queue_peak_mb": end["ingest/queue_peak_mb"],
        "learner_cpu_s": round(p["last"]["cpu_s"] - p["idle"]["cpu_s"], 2),
        "load_s": round(sent["seconds"], 2),
        "idle_rss_mb": round(p["idle"]["rss_mb"], 1),
        "peak_rss_mb": round(p["last"]["hwm_mb"], 1),
    }


def main():
    subprocess.run(
        ["cargo", "build", "--release", "-q", "-p", "valex-learner", "--bin", "valex-learner", "--example", "loadgen"],
        cwd=ROOT,
        check=True,
    )
    hopper = {"t": 256, "k": 8, "obs_dim": 11, "act_dim": 3}  # 2048 Hopper-v5 steps per chunk
    small = {"t": 32, "k": 1, "obs_dim": 11, "act_dim": 3}
    runs = {
        "valid": phase("valid", 15, **hopper),
        "valid_small_chunks": phase("small", 10, **small),
        "half_invalid": phase("mixed", 10, invalid_share=0.5, **hopper),
        "flood": phase("flood", 15, stall=15, invalid_share=0.2, actors=4, **hopper),
        "flood_twice_as_long": phase("flood2", 30, stall=30, invalid_share=0.2, actors=4, **hopper),
        # glibc's default (8 arenas per core), which the learner replaces with one (main.rs)
        "flood_glibc_default_arenas": phase(
            "flood3", 15, stall=15, invalid_share=0.2, actors=4, env={"MALLOC_ARENA_MAX": "16"}, **hopper
        ),
    }
    figs = {name: summary(p) for name, p in runs.items()}
    for name, p in runs.items():
        figs[name]["transitions_per_s"] = round(steady_rate(p["lines"], "transitions"))
        figs[name]["chunk_bytes"] = p["sent"]["chunk_bytes"]
        s = figs[name]
        if name in ("valid", "valid_small_chunks", "half_invalid"):  # the floods mostly evict
            s["learner_cpu_us_per_transition"] = round(1e6 * s["learner_cpu_s"] / s["received_transitions"], 4)
    mixed = runs["half_invalid"]
    invalid_msgs = [a["ingest/invalid"] + a["ingest/refused"] for a in mixed["lines"]]
    per_s = [b - a for a, b in zip(invalid_msgs, invalid_msgs[1:], strict=False) if b > a]
    figs["half_invalid"]["invalid_msgs_per_s"] = round(statistics.median(per_s[1:-1] or per_s)) if per_s else 0
    for name in ("valid", "valid_small_chunks", "half_invalid"):
        s = figs[name]
        assert s["received_transitions"] == s["sent_transitions"] and s["dropped_overflow"] == 0, (name, s)
    flood = figs["flood"]
    figures = {
        "valid_transitions_per_s": figs["valid"]["transitions_per_s"],
        "flood_peak_rss_mb": max(flood["peak_rss_mb"], figs["flood_twice_as_long"]["peak_rss_mb"]),
        "flood_peak_rss_mb_glibc_default_arenas": figs["flood_glibc_default_arenas"]["peak_rss_mb"],
        "chunk": {**hopper, "bytes": figs["valid"]["chunk_bytes"]},
        "phases": figs,
    }
    notes = (
        "One machine, 2 cores shared by the learner and the load generator (loopback TCP, zenoh client -> "
        "learner's router). transitions_per_s: median per-second count of transitions the learner decoded, "
        "validated, queued and admitted (version 0, the Hello's spaces); each phase but the flood checks that "
        "every sent valid transition was counted and none dropped. learner_cpu_us_per_transition: the "
        "learner's user+system CPU over the phase per received transition. Flood: 4 actors and a bad sender "
        "at full speed while the learner does not drain for 15 s (as in a long update): the queue holds at "
        "most its budget (ingest::QUEUE_BUDGET, 256 MiB = 268 MB), evicting the heaviest sender's oldest messages (dropped_overflow); peak RSS is "
        "VmHWM; flood_twice_as_long sends twice the data and must not need more memory; "
        "flood_glibc_default_arenas is the first flood with glibc's per-thread malloc arenas, which the "
        "learner replaces with one (main.rs) because each arena grows to hold the budget. Invalid kinds (loadgen.rs): garbage, truncated, short header, wrong protocol version, NaN, "
        "wrong shape, bad flag, impersonation, wrong spaces, future policy version, and every 1000th an "
        "oversized (64 MiB + 1) payload."
    )
    write_result("ingest", figures, notes)


if __name__ == "__main__":
    main()
