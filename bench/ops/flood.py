"""An authenticated flood (issue 18, item 7), on the multi-host harness (deploy/multihost: a
namespace per host, TLS with mutual authentication, the default-deny ACL per actor certificate).

A sync M1 Hopper-v5 run (configs/hopper-m1.toml, rollout.actors = 2, a fixed seed) with two
honest actors on their own hosts, run twice: without, then with a flooder on a host of its own —
learner/examples/flooder.rs with an actor certificate of its own (actor-9, in the ACL) that
publishes on ITS OWN rollout key, as fast as one client can, junk, oversized payloads
(DEFAULT_MAX_PAYLOAD + 1) and well-formed but wrong Rollouts. The flood starts once both honest
actors have joined and is stopped when --stop-before iterations remain, so that what it sent is
drained and counted before the last metrics row.

Compared: the learner's peak RSS (VmHWM, target <= 512 MB), the run's SPS over the flooded
window with/without (the honest actors' throughput, target >= 0.8), every bad message by counter
(the learner's ingest/invalid_<reason> and ingest/refused + ingest/dropped_overflow in the last
metrics row against what the flooder says it sent), the books (no chunk of the flooder trained:
books.audit) and the training metrics: rows identical once time/*, wall_s and ingest/* are
dropped. Writes bench/results/flood-authenticated.json (or --out). Root only; run it alone on a
quiet machine. --work keeps both runs' folders; a run whose folder holds a finished summary is
not run again (resume).

  python3 bench/ops/flood.py [--iterations 50] [--seed 1] [--oversized-every 100] [--router-host]
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import signal
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "bench"))
sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "deploy" / "multihost"))
import netns  # noqa: E402
from books import audit, jsonl  # noqa: E402
from cluster import Cluster, add_program_args, lab_ready, wait_for  # noqa: E402
from common import ROOT, write_result  # noqa: E402
from scaling import cpu_s  # noqa: E402

CONFIG = ROOT / "configs" / "hopper-m1.toml"
FLOODER = "actor-9"
HONEST = ["actor-0", "actor-1"]


def log(msg: str) -> None:
    print(f"[flood {time.strftime('%H:%M:%S')}] {msg}", flush=True)


def hwm_mb(pid: int) -> float | None:
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmHWM"):
                return int(line.split()[1]) / 1024
    except OSError:
        pass
    return None


def comparable(row: dict) -> dict:
    """A metrics row without what timing or the flood may change."""
    return {k: v for k, v in row.items() if not (k.startswith(("time/", "ingest/")) or k == "wall_s")}


def merge_flooders(logs: list, crashes: list) -> dict:
    """The totals of every flooder process: each one's last JSON line (its final totals, or for
    one that died, those of its last progress line: what it sent after that is not known)."""
    total = {
        "messages": 0,
        "bytes": 0,
        "link_losses": 0,
        "unrouted_s": 0.0,
        "put_errors": 0,
        "seconds": 0.0,
        "sent": {},
        "expected_counters": {},
    }
    for f_log in logs:
        lines = [ln for ln in f_log.read_text(errors="replace").splitlines() if ln.startswith("{")]
        if not lines:
            continue  # died before its first progress line
        last = json.loads(lines[-1])
        for k in ("messages", "bytes", "link_losses", "unrouted_s", "put_errors", "seconds"):
            total[k] += last.get(k) or 0
        for k in ("sent", "expected_counters"):
            for kind, n in last[k].items():
                total[k][kind] = total[k].get(kind, 0) + n
    if not total["messages"]:
        raise RuntimeError(f"the flooder printed no totals:\n{logs[-1].read_text(errors='replace')[-2000:]}")
    total["msgs_per_s"] = total["messages"] / total["seconds"]
    total["mb_per_s"] = total["bytes"] / total["seconds"] / 1e6
    total.update(processes=len(logs), crashes=crashes, counts_exact=not crashes)
    return total


def reap_flooders(name: str, floods: list, crashes: list, rows: int, restart) -> None:
    """Adds to ``crashes`` each flooder ([process, log, last CPU seconds read, handled]) that has
    died with an error since the last look: its exit, why (from its log) and the iteration; then
    calls ``restart`` for it, unless that is None (the flood is stopping)."""
    for f in floods:
        if f[3] or f[0].poll() is None or f[0].returncode == 0:
            continue
        f[3] = True
        text = f[1].read_text(errors="replace")
        why = next(
            (ln.strip() for ln in text.splitlines() if "memory allocation" in ln or "panicked" in ln),
            f"exit {f[0].returncode}",
        )
        crashes.append({"exit": f[0].returncode, "why": why[:200], "iteration": rows})
        log(
            f"{name}: the flooder died ({why[:120]}) at iteration {rows}"
            + ("" if restart is None else "; starting it again")
        )
        if restart is not None:
            restart()


def cpu_shares(pids: dict, c0: dict, dt: float, floods: list) -> dict:
    """Each process's CPU share over the ``dt`` seconds since its CPU seconds ``c0`` (100 = one
    core), and the flooders' together as of their last reading."""
    cpu = {k: round(100.0 * (cpu_s(p) - c0[k]) / dt, 1) for k, p in pids.items()}
    if floods:
        cpu["flooder"] = round(100.0 * sum(f[2] for f in floods) / dt, 1)
    return cpu


def flood_totals(name: str, floods: list, crashes: list, a) -> dict:
    """What the flooders sent (merge_flooders), once the last one has stopped."""
    if floods[-1][0].poll() is None:
        raise RuntimeError(
            f"{name}: the flooder was still running when the learner finished "
            f"(--stop-before {a.stop_before} of {a.iterations} iterations?)"
        )
    return merge_flooders([f[1] for f in floods], crashes)


def one_run(name: str, flood: bool, a, work: Path) -> dict:
    """One training run in a fresh lab; returns its summary (also written to work/summary.json)."""
    summary_file = work / "summary.json"
    if summary_file.exists():
        log(f"{name}: already done in {work} (resume)")
        return json.loads(summary_file.read_text())
    if work.exists():
        shutil.rmtree(work)
    work.mkdir(parents=True)
    run = f"flood-{name}-{os.getpid()}"
    hosts = ["router", "learner", "actor0", "actor1", "flooder"]
    with netns.Lab(hosts) as lab:
        c = Cluster(lab, work, run, 2, a.learner_bin, a.python, extra=(FLOODER,), learner_routes=not a.router_host)
        if a.zenoh_log:
            c.env["RUST_LOG"] = f"info,zenoh={a.zenoh_log}"
        if a.router_host:
            c.start_router()
        run_dir = work / "run"
        learner = c.start_learner(
            run_dir,
            "--config",
            str(CONFIG),
            "--name",
            run,
            "--set",
            "rollout.actors=2",
            "--set",
            f"run.seed={a.seed}",
            "--total-steps",
            str(2048 * a.iterations),
        )
        actors = [c.start_actor(i, "Hopper-v5", num_envs=1) for i in range(2)]
        procs = [learner, *actors]
        wait_for(
            f"{name}: both honest actors joined",
            lambda: all(f"actor {h} joined" in c.log("learner").read_text() for h in HONEST),
            180,
            procs,
        )
        # A flooder that dies (zenoh-link-tls corrupts its TLS state under load, eclipse-zenoh/zenoh#2557)
        # is started again, as an attacker would; its last totals line counts (see merge_flooders).
        floods: list = []  # [process, log, last CPU seconds read, handled]

        def start_flooder() -> None:
            f_log = work / f"flooder-{len(floods)}.log"
            p = lab.start(
                "flooder",
                [
                    a.flooder_bin,
                    "--connect",
                    c.endpoint,
                    "--zenoh-config",
                    c.config(FLOODER),
                    "--run",
                    run,
                    "--actor",
                    FLOODER,
                    "--victim",
                    HONEST[0],
                    "--oversized-every",
                    a.oversized_every,
                    "--progress-every",
                    0.5,
                ],
                f_log,
                env=c.env,
            )
            floods.append([p, f_log, 0.0, False])

        if flood:
            start_flooder()
            log(f"{name}: flooder started on {lab.ip('flooder')} as {FLOODER}")
        stop_at = a.iterations - a.stop_before
        # CPU shares from the join to the flood's end (the same span in the baseline), 100 = one core.
        pids = {"learner": learner.pid, "actor-0": actors[0].pid, "actor-1": actors[1].pid}
        t0, c0, cpu = time.monotonic(), {k: cpu_s(p) for k, p in pids.items()}, None
        peak, rows, last_print, stopping, crashes = 0.0, 0, 0, False, []
        deadline = time.monotonic() + a.timeout
        while learner.poll() is None:
            if time.monotonic() > deadline:
                raise RuntimeError(f"{name}: learner still running after {a.timeout:.0f} s; logs in {work}")
            peak = max(peak, hwm_mb(learner.pid) or 0.0)
            rows = len(jsonl(run_dir / "metrics.jsonl"))
            for f in floods:
                f[2] = max(f[2], cpu_s(f[0].pid)) if f[0].poll() is None else f[2]
            if cpu is None and rows >= stop_at:
                cpu = cpu_shares(pids, c0, time.monotonic() - t0, floods)
            if floods and not stopping and rows >= stop_at:
                if floods[-1][0].poll() is None:
                    os.kill(floods[-1][0].pid, signal.SIGINT)  # it stops between two puts and prints what it sent
                stopping = True
                log(f"{name}: iteration {rows} of {a.iterations}: flooder stopped")
            reap_flooders(name, floods, crashes, rows, None if stopping else start_flooder)
            if rows >= last_print + 10:
                last_print = rows
                log(f"{name}: iteration {rows} of {a.iterations}, learner VmHWM {peak:.0f} MB")
            time.sleep(0.25)
        if learner.returncode != 0:
            raise RuntimeError(f"{name}: learner exited {learner.returncode}:\n{c.log('learner').read_text()[-3000:]}")
        sent = flood_totals(name, floods, crashes, a) if floods else None
    rows = jsonl(run_dir / "metrics.jsonl")
    _, _, problems = audit(run_dir, HONEST)
    lo, hi = rows[a.warmup - 1], rows[stop_at - 1]
    summary = {
        "iterations": len(rows),
        "peak_rss_mb": round(peak, 1),
        "sps_window": [lo["iteration"], hi["iteration"]],
        "sps": round((hi["global_step"] - lo["global_step"]) / (hi["wall_s"] - lo["wall_s"]), 1),
        "collect_s_mean": round(sum(r["time/collect_s"] for r in rows[a.warmup : stop_at]) / (stop_at - a.warmup), 3),
        "update_s_mean": round(sum(r["time/update_s"] for r in rows[a.warmup : stop_at]) / (stop_at - a.warmup), 3),
        "last_row_ingest": {k: v for k, v in rows[-1].items() if k.startswith("ingest/")},
        "books_problems": problems,
        "flooder": sent,
        "cpu_pct": cpu,
        # Honest actors whose liveliness token dropped (the learner logs "actor X left").
        "honest_flaps": sum(c.log("learner").read_text().count(f"actor {h} left") for h in HONEST),
        "comparable_rows": [comparable(r) for r in rows],
    }
    summary_file.write_text(json.dumps(summary))
    log(
        f"{name}: {len(rows)} iterations, SPS {summary['sps']} over iterations {summary['sps_window']}, "
        f"peak RSS {summary['peak_rss_mb']} MB"
    )
    return summary


def counters(base: dict, flood: dict) -> dict:
    """What the flooder sent, per learner counter, against what the learner counted (flood run's
    last row minus the baseline's, which should hold zeros)."""
    got, ref = flood["last_row_ingest"], base["last_row_ingest"]
    delta = lambda k: got.get(f"ingest/{k}", 0) - ref.get(f"ingest/{k}", 0)  # noqa: E731
    expected = flood["flooder"]["expected_counters"]
    out = {}
    for counter, n in sorted(expected.items()):
        counted = delta(counter)
        if counter == "refused":  # decodable chunks wait in the flooder's queue lane: refused, or evicted from it
            counted += delta("dropped_overflow")
        out[counter] = {"sent": n, "counted": counted, "missing": n - counted}
    unexpected = {
        k[len("ingest/") :]: delta(k[len("ingest/") :])
        for k in got
        if k.startswith("ingest/invalid_") and k[len("ingest/") :] not in expected and delta(k[len("ingest/") :])
    }
    for v in out.values():
        v["counted_share"] = round(v["counted"] / v["sent"], 4) if v["sent"] else None
    return {
        "by_counter": out,
        "unexpected": unexpected,
        "sent_total": sum(expected.values()),
        "counted_total": sum(v["counted"] for v in out.values()),
        "dropped_overflow": delta("dropped_overflow"),
        "stale": delta("stale"),
        "invalid": delta("invalid"),
    }


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(
        prog="flood.py",
        description=__doc__.split("\n\n")[0],
        epilog="Full size, on a quiet machine: python3 bench/ops/flood.py (defaults)",
    )
    ap.add_argument("--iterations", type=int, default=50, help="iterations of 2048 steps per run")
    ap.add_argument("--seed", type=int, default=1, help="run.seed (actor seeds are fixed by the harness)")
    ap.add_argument("--warmup", type=int, default=2, help="iterations left out of the SPS window")
    ap.add_argument("--stop-before", type=int, default=2, help="the flood stops when this many iterations remain")
    ap.add_argument("--oversized-every", type=int, default=100, help="one oversized payload per this many messages")
    ap.add_argument(
        "--router-host",
        action="store_true",
        help="route through `valex-learner router` on its own host (default: the learner is the router)",
    )
    ap.add_argument(
        "--zenoh-log", metavar="LEVEL", help="zenoh's log level in the learner's and flooder's logs (default warn)"
    )
    ap.add_argument("--timeout", type=float, default=3600, help="seconds per run")
    add_program_args(ap)
    ap.add_argument(
        "--flooder-bin",
        type=Path,
        default=ROOT / "target/release/examples/flooder",
        help="cargo build --release -p valex-learner --example flooder",
    )
    ap.add_argument(
        "--work",
        type=Path,
        default=Path("/tmp/valex-flood"),
        help="both runs' folders; a run with a summary.json there is not repeated (delete it to redo)",
    )
    ap.add_argument("--out", type=Path, default=ROOT / "bench/results/flood-authenticated.json")
    a = ap.parse_args(argv)
    if a.warmup < 1 or a.iterations - a.stop_before <= a.warmup:
        ap.error("need 1 <= --warmup < --iterations - --stop-before")
    for b in (a.flooder_bin, a.learner_bin, a.python):
        if not b.is_file():
            print(
                f"error: {b} is missing (cargo build --release -p valex-learner --example flooder; "
                f"python3 -m venv .venv && .venv/bin/pip install -e 'actor-py[test]')",
                file=sys.stderr,
            )
            return 1
    if not lab_ready():
        return 1
    # Runs are keyed by their settings, so --work never mixes runs of another size.
    key = f"i{a.iterations}-s{a.seed}-o{a.oversized_every}-{'router' if a.router_host else 'learner'}"
    try:
        base = one_run("baseline", False, a, a.work / key / "baseline")
        flood = one_run("flooded", True, a, a.work / key / "flooded")
    except (RuntimeError, AssertionError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 1
    same = base["comparable_rows"] == flood["comparable_rows"]
    differ = [
        i + 1 for i, (x, y) in enumerate(zip(base["comparable_rows"], flood["comparable_rows"], strict=False)) if x != y
    ]
    ctr = counters(base, flood)
    ratio = round(flood["sps"] / base["sps"], 3)
    f = flood["flooder"]
    write_result(
        "flood-authenticated",
        {
            "others_throughput_ratio": ratio,
            "target_throughput_ratio": 0.8,
            "peak_rss_mb": flood["peak_rss_mb"],
            "baseline_peak_rss_mb": base["peak_rss_mb"],
            "target_peak_rss_mb": 512,
            "metrics_unchanged": same,
            "rows_differing": differ[:20],
            "books_ok": not base["books_problems"] and not flood["books_problems"],
            "books_problems": (base["books_problems"] + flood["books_problems"])[:10],
            "all_counted": all(v["missing"] == 0 for v in ctr["by_counter"].values()) and not ctr["unexpected"],
            # Every count in its right counter and none over what was sent; a lost link loses what it held.
            # (a dead flooder's last interval is not in `sent`, so its missing may go below 0)
            "counters_consistent": not ctr["unexpected"]
            and (
                bool(f["crashes"])
                or (
                    all(v["missing"] >= 0 for v in ctr["by_counter"].values())
                    and (bool(f.get("link_losses")) or all(v["missing"] == 0 for v in ctr["by_counter"].values()))
                )
            ),
            "honest_flaps": {"baseline": base.get("honest_flaps"), "flooded": flood.get("honest_flaps")},
            "counters": ctr,
            "flooder": {
                k: f.get(k)
                for k in (
                    "seconds",
                    "messages",
                    "bytes",
                    "msgs_per_s",
                    "mb_per_s",
                    "link_losses",
                    "unrouted_s",
                    "put_errors",
                    "processes",
                    "crashes",
                    "counts_exact",
                    "sent",
                )
            },
            "sps": {"baseline": base["sps"], "flooded": flood["sps"], "window_iterations": flood["sps_window"]},
            "collect_s_mean": {"baseline": base["collect_s_mean"], "flooded": flood["collect_s_mean"]},
            "update_s_mean": {"baseline": base["update_s_mean"], "flooded": flood["update_s_mean"]},
            "cpu_pct": {"baseline": base["cpu_pct"], "flooded": flood["cpu_pct"]},
            "iterations": a.iterations,
            "seed": a.seed,
            "topology": "router host" if a.router_host else "learner routes",
        },
        path=a.out,
        notes=(
            "configs/hopper-m1.toml, rollout.actors = 2 (one Hopper-v5 env each, T = 1024), sync, run.seed = seed, run "
            "twice on the multi-host harness (TLS, mutual authentication, default-deny ACL; learner as the router unless "
            "topology says otherwise). The flooder (learner/examples/flooder.rs) holds a valid certificate of its own "
            "(actor-9, in the ACL), never sends a Hello, and puts as fast as one client can (blocking congestion "
            "control) on its own rollout key, only while zenoh has a route to the learner's subscriber: garbage, truncated, short header, wrong protocol "
            "version, unknown kind, a Hello, NaN, wrong shape, bad flag, impersonation of actor-0, wrong spaces, a "
            "future policy version, and every oversized_every-th an oversized (64 MiB + 1) payload; from both honest "
            "actors' join until iteration iterations - 2, so everything it sent is drained before the last row. zenoh closes a link on which a blocking put waited "
            "5 s (wait_before_close) and the client reconnects: flooder.link_losses counts those, and what was in the "
            "link's queue then is lost (sent but never counted: counters.*.missing); counters_consistent = every "
            "message in the counter its kind belongs to, none counted twice, none missing unless a link was lost. "
            "honest_flaps: 'actor X left' lines of the honest actors in the learner's log. A flooder process that "
            "dies (flooder.crashes: zenoh-link-tls 1.10.2 reads and writes one rustls stream concurrently through an "
            "UnsafeCell, eclipse-zenoh/zenoh#2557, which corrupts TLS state under this load) is started again; its "
            "totals are those of its last progress line (every 0.5 s), so counts_exact is false then. "
            "counters: per learner counter, what the flooder expected (worked out with the protocol crate) against the "
            "flood run's last row (ingest/invalid_<reason>; decodable chunks end in ingest/refused or, evicted from the "
            "flooder's queue lane, ingest/dropped_overflow). others_throughput_ratio = run SPS (global steps / wall s "
            "over sps.window_iterations) flooded / baseline. peak_rss_mb = VmHWM of the learner. metrics_unchanged: "
            "every metrics.jsonl row equal once time/*, wall_s and ingest/* are dropped. books_ok: books.audit, every "
            "trained chunk an honest actor's. cpu_pct: CPU seconds per wall second (100 = one core) of each process "
            "from the honest actors' join to the flood's end, and over the same span of the baseline."
        ),
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
