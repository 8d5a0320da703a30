"""Weights broadcast measured where it lives (issue 18, item 6), on the multi-host harness
(deploy/multihost: a network namespace per host, TLS with mutual authentication, the default-deny
ACL per actor certificate, `valex-learner router` on the router host).

receivers_only: the preset's real Weights message (Hopper-v5 M2 size, learner/examples/broadcast.rs
`size`) published --versions times, one every --interval-ms, by a client with the learner's
certificate on the learner host, through the router, to N = 1, 4, 16, 64 receivers that only
receive: each its own zenoh session with an actor certificate of its own (actor-0 …, all in the
ACL), spread round-robin over --hosts receiver namespaces, several sessions per receiver process.
Latency per (receiver, version) = arrival stamp in the zenoh callback − the publisher's stamp
just before the put; namespaces share the kernel's CLOCK_REALTIME.

full_actors: real `valex-actor` programs stepping Hopper-v5 (sync M2 training, configs/hopper-m2.toml,
the real learner as the router's client): the learner's stamp (`RUST_LOG=valex_learner::broadcast=debug`)
against each actor's `--weights-log`, as bench/perf/scaling.py does, with the host's load average,
its CPU busy share and each process's CPU share over the measured window.

Writes bench/results/broadcast-latency.json (or --out) after every measurement, keeping the keys
of bench/perf/scaling.py's Sleep-v0 run (p99_ms.<n>, p50_ms, by_actors) from --carry-from unchanged.
--resume skips the measurements the output file already holds. Root only; run it alone on a
quiet machine (`flock -x /work/cpu.lock ...`).

  python3 bench/perf/broadcast.py [--receivers 1 4 16 64] [--versions 100] [--interval-ms 30]
                             [--full-actors 1 2 4 8] [--full-iterations 60] [--parts receivers full]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "bench"))
sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "deploy" / "multihost"))
import netns  # noqa: E402
from books import jsonl  # noqa: E402
from cluster import Cluster, add_program_args, lab_ready, wait_for  # noqa: E402
from common import ROOT, write_result  # noqa: E402
from scaling import cpu_s, latencies  # noqa: E402

RESULT = ROOT / "bench" / "results" / "broadcast-latency.json"
CARRIED = ("actors", "by_actors", "target_p99_ms", "p50_ms", "p99_ms")  # bench/perf/scaling.py's keys
FULL_CONFIG = ROOT / "configs" / "hopper-m2.toml"
TARGETS = {"16": 5.0, "64": 10.0}


def log(msg: str) -> None:
    print(f"[broadcast {time.strftime('%H:%M:%S')}] {msg}", flush=True)


def stats(lat: list) -> dict:
    if not lat:
        return {"samples": 0, "p50_ms": None, "p99_ms": None, "max_ms": None}
    return {
        "samples": len(lat),
        "p50_ms": round(float(np.percentile(lat, 50)), 3),
        "p99_ms": round(float(np.percentile(lat, 99)), 3),
        "max_ms": round(float(max(lat)), 3),
    }


class Load:
    """CPU seconds of some processes, the 1-min load average and the host's busy share, sampled
    between :meth:`start` and :meth:`stop`."""

    def __init__(self, pids: dict):
        self.pids, self.loadavg = pids, []

    @staticmethod
    def _host() -> tuple:
        f = [int(x) for x in Path("/proc/stat").read_text().split("\n", 1)[0].split()[1:]]
        return sum(f), f[3] + f[4]  # total, idle + iowait

    def start(self) -> None:
        self.t0, self.c0, self.h0 = time.monotonic(), {k: cpu_s(p) for k, p in self.pids.items()}, self._host()

    def sample(self) -> None:
        self.loadavg.append(os.getloadavg()[0])
        # A process that has exited reads 0: keep its last reading.
        prev = getattr(self, "c1", self.c0)
        self.t1, self.h1 = time.monotonic(), self._host()
        self.c1 = {k: max(cpu_s(p), prev[k]) for k, p in self.pids.items()}

    def report(self) -> dict:
        dt = max(self.t1 - self.t0, 1e-9)
        (tot0, idle0), (tot1, idle1) = self.h0, self.h1
        share = {k: round(100.0 * (self.c1[k] - self.c0[k]) / dt, 1) for k in self.pids}
        return {
            "window_s": round(dt, 2),
            "cpu_pct": share,
            "host_busy_pct": round(100.0 * (1 - (idle1 - idle0) / max(tot1 - tot0, 1)), 1),
            "loadavg_1m_mean": round(float(np.mean(self.loadavg)), 2) if self.loadavg else None,
            "loadavg_1m_max": round(float(max(self.loadavg)), 2) if self.loadavg else None,
        }


def payload_bytes(a) -> int:
    r = subprocess.run([str(a.broadcast_bin), "size"], capture_output=True, text=True, check=True)
    return json.loads(r.stdout)["payload_bytes"]


def arrivals(paths: list) -> dict:
    """{(name, version): first arrival time} from receiver logs."""
    out = {}
    for p in paths:
        if not p.exists():
            continue
        for line in p.read_text().splitlines():
            parts = line.split()
            if len(parts) == 4:
                out.setdefault((parts[0], int(parts[1])), float(parts[2]))
    return out


def receivers_one(n: int, lab, c: Cluster, a, work: Path) -> dict:
    hosts = [f"recv{i}" for i in range(min(n, a.hosts))]
    names = [f"actor-{i}" for i in range(n)]
    groups = {h: names[i :: len(hosts)] for i, h in enumerate(hosts)}
    go, stamps = work / f"go-{n}", work / f"stamps-{n}.log"
    outs = {h: work / f"arrivals-{n}-{h}.log" for h in hosts}
    timeout = a.ready_timeout + a.versions * a.interval_ms / 1e3 + 60
    pub = lab.start(
        "learner",
        [
            a.broadcast_bin,
            "publish",
            "--connect",
            c.endpoint,
            "--run",
            c.run,
            "--zenoh-config",
            c.config("learner"),
            "--versions",
            a.versions,
            "--interval-ms",
            a.interval_ms,
            "--go-file",
            go,
            "--ready-timeout",
            a.ready_timeout,
            "--stamps",
            stamps,
        ],
        work / f"publisher-{n}.log",
    )
    recv = {
        h: lab.start(
            h,
            [
                a.broadcast_bin,
                "receive",
                "--connect",
                c.endpoint,
                "--run",
                c.run,
                "--config-dir",
                c.dir,
                "--names",
                ",".join(groups[h]),
                "--last",
                a.versions,
                "--timeout",
                timeout,
                "--out",
                outs[h],
            ],
            work / f"receiver-{n}-{h}.log",
        )
        for h in hosts
    }
    procs = [pub, *recv.values()]

    def warm() -> bool:
        seen = {k[0] for k in arrivals(list(outs.values())) if k[1] == 0}
        return len(seen) == n

    wait_for(f"N={n}: every receiver's first warm-up arrival", warm, a.ready_timeout, procs)
    load = Load({"router": c.router.pid, "publisher": pub.pid, **{f"receivers_{h}": p.pid for h, p in recv.items()}})
    load.start()
    go.touch()
    log(f"N={n}: {n} sessions on {len(hosts)} hosts warm; publishing {a.versions} versions every {a.interval_ms:g} ms")
    end = time.monotonic() + timeout
    while pub.poll() is None or any(p.poll() is None for p in recv.values()):
        if time.monotonic() > end:
            raise RuntimeError(f"N={n}: publisher or receivers still running after {timeout:.0f} s; logs in {work}")
        load.sample()
        time.sleep(0.5)
    logs = [work / f"publisher-{n}.log", *(work / f"receiver-{n}-{h}.log" for h in hosts)]
    bad = {f.name: p.returncode for f, p in zip(logs, procs, strict=True) if p.returncode != 0}
    if bad:
        tails = "\n".join(f"--- {f.name}\n{f.read_text()[-1500:]}" for f in logs)
        raise RuntimeError(f"N={n}: exit codes {bad}\n{tails}")
    published = {int(v): float(t) for v, t in (ln.split() for ln in stamps.read_text().splitlines()) if int(v) >= 1}
    got = arrivals(list(outs.values()))
    lat = [(got[(nm, v)] - t) * 1000.0 for nm in names for v, t in published.items() if (nm, v) in got]
    summaries = [
        json.loads(ln)
        for h in hosts
        for ln in (work / f"receiver-{n}-{h}.log").read_text().splitlines()
        if ln.startswith("{")
    ]
    per_receiver_p99 = [
        stats([(got[(nm, v)] - t) * 1000.0 for v, t in published.items() if (nm, v) in got])["p99_ms"] for nm in names
    ]
    return {
        "receivers": n,
        "hosts": len(hosts),
        "sessions_per_host": max(len(g) for g in groups.values()),
        "versions": len(published),
        **stats(lat),
        "lost": n * len(published) - len(lat),
        "undecodable": sum(s.get("undecodable", 0) for s in summaries),
        "worst_receiver_p99_ms": max((x for x in per_receiver_p99 if x is not None), default=None),
        "load": load.report(),
    }


def receivers_only(a, done: dict, save) -> None:
    todo = [n for n in a.receivers if str(n) not in done]
    if not todo:
        return
    hosts = ["router", "learner"] + [f"recv{i}" for i in range(min(max(todo), a.hosts))]
    with tempfile.TemporaryDirectory() as tmp, netns.Lab(hosts) as lab:
        work = Path(a.keep or tmp) / "receivers"
        work.mkdir(parents=True, exist_ok=True)
        run = f"broadcast-{os.getpid()}"
        log(f"receivers_only: certificates for {max(todo)} receivers, router on {lab.ip('router')}")
        c = Cluster(lab, work, run, max(todo), a.learner_bin, a.python)
        c.router = c.start_router()
        for n in todo:
            done[str(n)] = receivers_one(n, lab, c, a, work)
            r = done[str(n)]
            log(
                f"N={n}: p50 {r['p50_ms']} ms, p99 {r['p99_ms']} ms, max {r['max_ms']} ms, lost {r['lost']}, "
                f"load {r['load']['loadavg_1m_mean']}"
            )
            save()


def full_one(n: int, a, work: Path) -> dict:
    iterations = a.full_warmup + a.full_iterations
    run = f"bcast-full-{n}-{os.getpid()}"
    hosts = ["router", "learner"] + [f"actor{i}" for i in range(n)]
    with netns.Lab(hosts) as lab:
        c = Cluster(lab, work, run, n, a.learner_bin, a.python, learner_routes=a.full_learner_routes)
        c.env.update(RUST_LOG="info,zenoh=warn,valex_learner::broadcast=debug")
        router = None if a.full_learner_routes else c.start_router()
        run_dir = work / "run"
        learner = c.start_learner(
            run_dir,
            "--config",
            str(FULL_CONFIG),
            "--name",
            run,
            "--set",
            f"rollout.actors={n}",
            "--set",
            f"run.seed={a.seed}",
            "--total-steps",
            str(2048 * iterations),
        )
        wlogs = [work / f"weights-{i}.log" for i in range(n)]
        actors = [
            c.start_actor(i, "Hopper-v5", num_envs=1, extra=["--weights-log", wlogs[i], "--log-every", "50"])
            for i in range(n)
        ]
        load = Load(
            {
                "learner": learner.pid,
                **({"router": router.pid} if router else {}),
                **{f"actor{i}": p.pid for i, p in enumerate(actors)},
            }
        )
        started, deadline = False, time.monotonic() + a.timeout
        rows = 0
        while learner.poll() is None:
            if time.monotonic() > deadline:
                raise RuntimeError(f"N={n}: learner still running after {a.timeout:.0f} s; logs in {work}")
            rows = len(jsonl(run_dir / "metrics.jsonl"))
            if not started and rows >= a.full_warmup:
                load.start()
                started = True
                log(f"full N={n}: warm-up done, measuring {a.full_iterations} iterations")
            elif started and rows < iterations:  # the steady window ends before the final export and eval
                load.sample()
            time.sleep(0.5)
        if learner.returncode != 0:
            raise RuntimeError(
                f"full N={n}: learner exited {learner.returncode}:\n{c.log('learner').read_text()[-3000:]}"
            )
        if not started or not hasattr(load, "t1"):
            raise RuntimeError(f"full N={n}: the run ended before a measured window (warm-up {a.full_warmup})")
        lat = latencies(c.log("learner"), wlogs, a.full_warmup)
        steady = jsonl(run_dir / "metrics.jsonl")[a.full_warmup - 1 :]
        rep = load.report()
        actor_pct = [v for k, v in rep["cpu_pct"].items() if k.startswith("actor")]
        return {
            "actors": n,
            "iterations": len(steady) + a.full_warmup - 1,
            "versions_measured": a.full_iterations + 1,
            **stats(lat),
            "expected_samples": n
            * (a.full_iterations + 1),  # versions warmup..last, the last one after the final update
            "sps": round(
                (steady[-1]["global_step"] - steady[0]["global_step"]) / (steady[-1]["wall_s"] - steady[0]["wall_s"]), 1
            ),
            "update_s_mean": round(float(np.mean([r["time/update_s"] for r in steady[1:]])), 3),
            "learner_cpu_pct": rep["cpu_pct"]["learner"],
            "router_cpu_pct": rep["cpu_pct"].get("router"),
            "actor_cpu_pct_mean": round(float(np.mean(actor_pct)), 1),
            "host_busy_pct": rep["host_busy_pct"],
            "loadavg_1m_mean": rep["loadavg_1m_mean"],
            "loadavg_1m_max": rep["loadavg_1m_max"],
            "window_s": rep["window_s"],
        }


def full_actors(a, done: dict, save) -> None:
    for n in a.full_actors:
        if str(n) in done:
            continue
        log(f"full N={n}: Hopper-v5 M2 sync, {a.full_warmup} + {a.full_iterations} iterations of 2048 steps")
        with tempfile.TemporaryDirectory() as tmp:
            work = Path(a.keep or tmp) / f"full-{n}"
            work.mkdir(parents=True, exist_ok=True)
            done[str(n)] = full_one(n, a, work)
        r = done[str(n)]
        log(
            f"full N={n}: p50 {r['p50_ms']} ms, p99 {r['p99_ms']} ms ({r['samples']} samples), "
            f"load {r['loadavg_1m_mean']}, host busy {r['host_busy_pct']} %"
        )
        save()


def carried(path: Path) -> dict:
    """bench/perf/scaling.py's figures, unchanged, and where they came from."""
    if not path.exists():
        return {}
    old = json.loads(path.read_text())
    fig = old.get("figures", {})
    out = {k: fig[k] for k in CARRIED if k in fig}
    out["sleep_v0_source"] = fig.get("sleep_v0_source") or {k: old.get(k) for k in ("command", "commit", "date")}
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(
        prog="broadcast.py",
        description=__doc__.split("\n\n")[0],
        epilog="Full size, on a quiet machine: python3 bench/perf/broadcast.py (defaults)",
    )
    ap.add_argument("--parts", nargs="+", choices=["receivers", "full"], default=["receivers", "full"])
    ap.add_argument("--receivers", type=int, nargs="+", default=[1, 4, 16, 64], help="N receiver sessions")
    ap.add_argument("--hosts", type=int, default=8, help="receiver namespaces the sessions are spread over")
    ap.add_argument("--versions", type=int, default=100, help="measured publications per N (after a warm-up)")
    ap.add_argument("--interval-ms", type=float, default=30.0, help="pause between two publications")
    ap.add_argument("--ready-timeout", type=float, default=120.0, help="seconds for every receiver to get a warm-up")
    ap.add_argument("--full-actors", type=int, nargs="+", default=[1, 2, 4, 8])
    ap.add_argument("--full-iterations", type=int, default=60, help="measured iterations (versions) per N")
    ap.add_argument("--full-warmup", type=int, default=3, help="iterations left out (actors joining)")
    ap.add_argument(
        "--full-learner-routes",
        action="store_true",
        help="full_actors with the learner as the router (bench/perf/scaling.py's topology) instead of the router host",
    )
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--timeout", type=float, default=3600, help="seconds per full-actors run")
    add_program_args(ap)
    ap.add_argument(
        "--broadcast-bin",
        type=Path,
        default=ROOT / "target/release/examples/broadcast",
        help="cargo build --release -p valex-learner --example broadcast",
    )
    ap.add_argument(
        "--out", type=Path, default=RESULT, help="results file (default: bench/results/broadcast-latency.json)"
    )
    ap.add_argument("--carry-from", type=Path, default=RESULT, help="file whose Sleep-v0 keys are kept")
    ap.add_argument("--resume", action="store_true", help="skip the measurements --out already holds")
    ap.add_argument("--keep", type=Path, help="folder for certificates, configs and logs (default: temporary)")
    a = ap.parse_args(argv)
    for b in (a.broadcast_bin, a.learner_bin):
        if not b.is_file():
            print(
                f"error: {b} is missing (cargo build --release -p valex-learner --example broadcast)", file=sys.stderr
            )
            return 1
    if "full" in a.parts and not a.python.is_file():
        print(
            f"error: {a.python} is missing (python3 -m venv .venv && .venv/bin/pip install -e 'actor-py[test]')",
            file=sys.stderr,
        )
        return 1
    if not lab_ready():
        return 1
    base = carried(a.carry_from)
    prev = json.loads(a.out.read_text())["figures"] if a.resume and a.out.exists() else {}
    recv = prev.get("receivers_only", {}).get("by_n", {})
    full = prev.get("full_actors", {}).get("by_actors", {})
    size = payload_bytes(a)
    if prev and prev.get("payload_bytes") not in (None, size):
        print(
            f"error: --resume: {a.out} was made with a {prev['payload_bytes']}-byte message, this one is {size}",
            file=sys.stderr,
        )
        return 1
    log(
        f"payload {size} bytes; resuming with receivers {sorted(recv, key=int)}, full {sorted(full, key=int)}"
        if a.resume
        else f"payload {size} bytes"
    )

    def save() -> None:
        order = lambda d: dict(sorted(d.items(), key=lambda kv: int(kv[0])))  # noqa: E731
        r, f = order(recv), order(full)
        figures = {
            **base,
            "payload_bytes": size,
            "receivers_only": {
                "p50_ms": {k: v["p50_ms"] for k, v in r.items()},
                "p99_ms": {k: v["p99_ms"] for k, v in r.items()},
                "max_ms": {k: v["max_ms"] for k, v in r.items()},
                "target_p99_ms": TARGETS,
                "targets_met": {
                    k: r[k]["p99_ms"] is not None and r[k]["p99_ms"] <= t for k, t in TARGETS.items() if k in r
                },
                "versions": a.versions,
                "interval_ms": a.interval_ms,
                "by_n": r,
            },
            "full_actors": {
                "p50_ms": {k: v["p50_ms"] for k, v in f.items()},
                "p99_ms": {k: v["p99_ms"] for k, v in f.items()},
                "max_ms": {k: v["max_ms"] for k, v in f.items()},
                "loadavg_1m_mean": {k: v["loadavg_1m_mean"] for k, v in f.items()},
                "host_busy_pct": {k: v["host_busy_pct"] for k, v in f.items()},
                "config": "configs/hopper-m2.toml",
                "seed": a.seed,
                "topology": "learner routes" if a.full_learner_routes else "router host",
                "by_actors": f,
            },
        }
        write_result(
            "broadcast-latency",
            figures,
            path=a.out,
            notes=(
                "Top-level actors, by_actors, p50_ms, p99_ms and target_p99_ms are carried over unchanged from "
                "bench/perf/scaling.py's valex/Sleep-v0 run (sleep_v0_source): 1-16 Python actor processes on 2 cores, learner "
                "as the router, which mostly measures the scheduler. receivers_only: learner/examples/broadcast.rs publishes "
                f"the real Hopper-v5 M2 Weights message ({size} bytes: obs 11, act 3, hidden [64, 64], pi_i and pi_e) with "
                "the learner's certificate through `valex-learner router` (TLS, mutual authentication, default-deny ACL) "
                "on its own namespace to N receiver sessions, each with its own actor certificate, spread round-robin "
                "over up to 8 receiver namespaces (several sessions per process); one publication every interval_ms after "
                "a warm-up every session received; latency per (receiver, version) = stamp in the receiver's zenoh "
                "callback - the publisher's stamp just before put (CLOCK_REALTIME, one kernel). lost = pairs never "
                "received. full_actors: valex-actor on Hopper-v5, sync M2 (configs/hopper-m2.toml, rollout.actors = N, "
                "one env each) with the real learner as a client of the same kind of router; learner stamp "
                "(RUST_LOG=valex_learner::broadcast=debug) against valex-actor --weights-log after the warm-up; "
                "loadavg_1m and host_busy_pct (from /proc/stat, 100 = every core busy) over the measured window, "
                "cpu_pct per process (100 = one core)."
            ),
        )

    try:
        if "receivers" in a.parts:
            receivers_only(a, recv, save)
        if "full" in a.parts:
            full_actors(a, full, save)
    except (RuntimeError, AssertionError) as e:
        if recv or full:
            save()
        print(f"error: {e}", file=sys.stderr)
        return 1
    save()
    return 0


if __name__ == "__main__":
    sys.exit(main())
