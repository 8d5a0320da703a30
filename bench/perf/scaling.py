"""Scaling past this machine's cores, simulated (issue 9, item 8): N actor hosts, each its own
network namespace on the multi-host harness (deploy/multihost/: TLS, the ACL, the learner as the
router), stepping valex/Sleep-v0 — a step costs --step-ms of wall time and almost no CPU — for
N = 1, 2, 4, 8, 16. Per N: steady-state SPS (metrics.jsonl, after --warmup iterations),
efficiency SPS(N) / (N · SPS(1)), each process's CPU share, and the weight-broadcast latency:
the learner's wall-clock stamp just before it publishes version v
(`RUST_LOG=valex_learner::broadcast=debug`) against each actor's arrival stamp
(`valex-actor --weights-log`); namespaces share the host's clock.

Writes bench/results/scaling.json and broadcast-latency.json after every N (partial results
survive an interrupted sweep). Root only; run it alone (`flock -x /work/cpu.lock ...`).

  python3 bench/perf/scaling.py [--actors 1 2 4 8 16] [--step-ms 5] [--envs-per-actor 4] [--steps-per-chunk 64]
"""

from __future__ import annotations

import argparse
import os
import re
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "bench"))
sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "deploy" / "multihost"))
import netns  # noqa: E402
from books import jsonl  # noqa: E402
from cluster import Cluster, add_program_args, lab_ready  # noqa: E402
from common import ROOT, write_result  # noqa: E402

CONFIG = ROOT / "bench" / "sleep-scaling.toml"
ENV_ID = "valex/Sleep-v0"
PUBLISHED = re.compile(r"weights v(\d+) published at unix ([0-9.]+)")
TICK = os.sysconf("SC_CLK_TCK")


def cpu_s(pid: int) -> float:
    """User + system CPU seconds of a live process (0 once it is gone)."""
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except OSError:
        return 0.0
    return (int(fields[11]) + int(fields[12])) / TICK


def latencies(learner_log: Path, actor_logs: list, first_version: int) -> list:
    """Milliseconds from publication to arrival, one per (actor, version) pair with version ≥ first_version."""
    published = {int(v): float(t) for v, t in PUBLISHED.findall(learner_log.read_text())}
    out = []
    for log in actor_logs:
        for line in log.read_text().splitlines():
            v, t = line.split()
            if int(v) >= first_version and int(v) in published:
                out.append((float(t) - published[int(v)]) * 1000.0)
    return out


def run_one(n: int, a, work: Path) -> dict:
    batch = n * a.envs_per_actor * a.steps_per_chunk
    iterations = a.warmup + a.iterations
    run = f"scaling-{n}-{os.getpid()}"
    hosts = ["router", "learner"] + [f"actor{i}" for i in range(n)]
    with netns.Lab(hosts) as lab:
        c = Cluster(lab, work, run, n, a.learner_bin, a.python, learner_routes=True)
        c.env.update(RUST_LOG="info,zenoh=warn,valex_learner::broadcast=debug", VALEX_SLEEP_STEP_MS=str(a.step_ms))
        run_dir = work / "run"
        learner = c.start_learner(
            run_dir,
            "--config",
            str(CONFIG),
            "--name",
            run,
            "--set",
            f"rollout.actors={n}",
            "--set",
            f"rollout.envs_per_actor={a.envs_per_actor}",
            "--set",
            f"rollout.batch_steps={batch}",
            "--total-steps",
            str(batch * iterations),
        )
        wlogs = [work / f"weights-{i}.log" for i in range(n)]
        actors = [
            c.start_actor(
                i,
                ENV_ID,
                seed=1000 * (i + 1),
                num_envs=a.envs_per_actor,
                extra=["--weights-log", wlogs[i], "--log-every", "50"],
            )
            for i in range(n)
        ]
        pids = [learner.pid] + [p.pid for p in actors]
        samples = []  # (iterations done, wall time, cpu seconds per pid)
        deadline = time.monotonic() + a.timeout
        while learner.poll() is None:
            if time.monotonic() > deadline:
                raise RuntimeError(f"N={n}: learner still running after {a.timeout} s; logs in {work}")
            samples.append((len(jsonl(run_dir / "metrics.jsonl")), time.monotonic(), [cpu_s(p) for p in pids]))
            time.sleep(0.5)
        if learner.returncode != 0:
            raise RuntimeError(f"N={n}: learner exited {learner.returncode}:\n{c.log('learner').read_text()[-3000:]}")
        rows = jsonl(run_dir / "metrics.jsonl")
        # CPU over the steady window: from the first sample past the warm-up to the last one before
        # the final iteration (after it the learner exports and evaluates).
        window = [s for s in samples if a.warmup <= s[0] < len(rows)]
        (_, t0, c0), (_, t1, c1) = window[0], window[-1]
        share = [100.0 * (y - x) / (t1 - t0) for x, y in zip(c0, c1, strict=True)]
        steady = rows[a.warmup - 1 :]
        sps = (steady[-1]["global_step"] - steady[0]["global_step"]) / (steady[-1]["wall_s"] - steady[0]["wall_s"])
        lat = latencies(c.log("learner"), wlogs, a.warmup)
        return {
            "actors": n,
            "batch_steps": batch,
            "iterations": len(rows),
            "sps": round(sps, 1),
            "collect_s_mean": round(float(np.mean([r["time/collect_s"] for r in steady[1:]])), 4),
            "update_s_mean": round(float(np.mean([r["time/update_s"] for r in steady[1:]])), 4),
            "learner_cpu_pct": round(share[0], 1),
            "actor_cpu_pct_mean": round(float(np.mean(share[1:])), 1),
            "actor_cpu_pct_max": round(max(share[1:]), 1),
            "latency_samples": len(lat),
            "latency_p50_ms": round(float(np.percentile(lat, 50)), 3) if lat else None,
            "latency_p99_ms": round(float(np.percentile(lat, 99)), 3) if lat else None,
            "latency_max_ms": round(max(lat), 3) if lat else None,
        }


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="scaling.py", description=__doc__.split("\n\n")[0])
    ap.add_argument("--actors", type=int, nargs="+", default=[1, 2, 4, 8, 16])
    ap.add_argument("--step-ms", type=float, default=5.0)
    ap.add_argument("--envs-per-actor", type=int, default=4)
    ap.add_argument("--steps-per-chunk", type=int, default=64, help="T")
    ap.add_argument("--warmup", type=int, default=5, help="iterations left out of SPS and latency (actors joining)")
    ap.add_argument("--iterations", type=int, default=45, help="measured iterations per N")
    ap.add_argument("--timeout", type=float, default=600)
    add_program_args(ap)
    a = ap.parse_args(argv)
    if not lab_ready():
        return 1
    per_n = {}
    for n in a.actors:
        with tempfile.TemporaryDirectory() as tmp:
            per_n[n] = run_one(n, a, Path(tmp))
        print(per_n[n], flush=True)
        base = per_n.get(1, {}).get("sps")
        scaling = {
            "sps": {str(k): v["sps"] for k, v in per_n.items()},
            "efficiency": {str(k): round(v["sps"] / (k * base), 3) for k, v in per_n.items()} if base else None,
            "target_efficiency": 0.9,
            "step_ms": a.step_ms,
            "envs_per_actor": a.envs_per_actor,
            "steps_per_chunk": a.steps_per_chunk,
            "ideal_sps_per_actor": round(a.envs_per_actor * 1000.0 / (a.envs_per_actor * a.step_ms), 1),
            "runs": list(per_n.values()),
        }
        write_result(
            "scaling",
            scaling,
            notes=(
                "valex/Sleep-v0 (a step sleeps step_ms; K envs of an actor are stepped one after another, so one "
                "actor's ceiling is 1000/step_ms steps/s), M1 sync, one namespace per actor host plus a learner "
                "namespace (learner = router, TLS + ACL), on one 2-core machine. Weak scaling: every actor sends "
                "K*T steps per version, batch = N*K*T, 4 PPO epochs of 4 minibatches. sps = steady-state "
                "global steps per second from metrics.jsonl after the warm-up iterations; cpu_pct = CPU seconds "
                "per wall second over the same window from /proc (100 = one core)."
            ),
        )
        lat = {
            str(k): {
                "p50_ms": v["latency_p50_ms"],
                "p99_ms": v["latency_p99_ms"],
                "max_ms": v["latency_max_ms"],
                "samples": v["latency_samples"],
            }
            for k, v in per_n.items()
        }
        write_result(
            "broadcast-latency",
            {
                "actors": [k for k in per_n],
                "by_actors": lat,
                "target_p99_ms": 5.0,
                "p50_ms": {k: v["p50_ms"] for k, v in lat.items()},
                "p99_ms": {k: v["p99_ms"] for k, v in lat.items()},
            },
            notes=(
                "Per (actor, version) pair after the warm-up: actor arrival stamp (zenoh callback, valex-actor "
                "--weights-log, time.time()) minus the learner's stamp taken just before it puts version v "
                "(RUST_LOG=valex_learner::broadcast=debug). All namespaces share one kernel clock. In sync mode "
                "every actor is idle, polling, when weights go out. Same runs as scaling.json."
            ),
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
