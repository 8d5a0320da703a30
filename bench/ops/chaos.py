"""The chaos run (issue 18, item 5): M1 on Hopper-v5 across the multi-host harness
(deploy/multihost/: a router, a learner and --actors actor hosts in network namespaces, TLS and
the ACL, a 3 s zenoh lease so that cut links drop sessions), trained to a fixed step budget, once
undisturbed and once while a seeded random schedule injects faults one after another, every
--min-gap..--max-gap seconds, in rounds that hold each kind once in a random order:

- actor_kill: SIGKILL one actor, restart it with its id (and a fresh seed) 1-6 s later;
- learner_kill: SIGKILL the learner, restart it with `--resume` 1-5 s later (only once a
  checkpoint exists);
- link_down: take one host's link (an actor's, or the learner's) down for 2-8 s, past the lease.

No fault is started once the run is past --quiet-after of its budget: a learner killed during
the final export and evaluation cannot be resumed (the run is complete) and would leave no
eval.json. Then the books are audited (deploy/multihost/books.py plus the checks below).

The rule, fixed before the runs (seeds --seeds, each trained undisturbed and disturbed):
each seed's disturbed final return lies within 2 x (the sample std of the undisturbed final
returns over the seeds) of that seed's undisturbed return, and the mean disturbed return is at
least 0.9 x the mean undisturbed return; and every run's counters are consistent.

Resumable: bench/results/chaos.json is rewritten after every run, and a run already recorded
there for the same env, budget, actors and fault seed is not trained again. Root.

  python3 bench/ops/chaos.py [--seeds 1 2 3] [--fault-seed 7] [--total-steps 1000000] [--fresh]
"""

from __future__ import annotations

import argparse
import json
import os
import random
import signal
import statistics
import subprocess
import sys
import tempfile
import time
from collections import Counter
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "bench"))
sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "deploy" / "multihost"))
import books  # noqa: E402
import netns  # noqa: E402
from cluster import Cluster, add_program_args, lab_ready  # noqa: E402
from common import ROOT, write_result  # noqa: E402

CONFIG = ROOT / "configs" / "hopper-m1.toml"
ENV_ID = "Hopper-v5"
ENVS_PER_ACTOR = 2
RULE = (
    "for each seed, |disturbed - undisturbed| <= 2 * sample std of the undisturbed final returns over the "
    "seeds, and mean(disturbed) >= 0.9 * mean(undisturbed); counters consistent in every run"
)
LEASE_MS = 3000
KINDS = ["actor_kill", "learner_kill", "link_down"]


class Run:
    """One training on a fresh lab: learner, actors, and the restarts a fault schedule asks for."""

    def __init__(self, lab: netns.Lab, work: Path, a, seed: int):
        self.a, self.seed, self.lab = a, seed, lab
        self.c = Cluster(lab, work, f"chaos-{seed}-{os.getpid()}", a.actors, a.learner_bin, a.python, lease_ms=LEASE_MS)
        self.run_dir = work / "run"
        self.restarts = Counter()
        self.c.start_router()
        self.learner = self.c.start_learner(
            self.run_dir,
            "--config",
            str(CONFIG),
            "--name",
            self.c.run,
            "--seed",
            str(seed),
            "--total-steps",
            str(a.total_steps),
            "--set",
            f"rollout.actors={a.actors}",
            "--set",
            f"rollout.envs_per_actor={ENVS_PER_ACTOR}",
            "--set",
            "checkpoint.every_iterations=10",
            "--set",
            "actors.stall_timeout_s=120",
        )
        self.actors = [self.start_actor(i) for i in range(a.actors)]

    def start_actor(self, i: int) -> subprocess.Popen:
        seed = self.seed * 1000003 + 10000 * (i + 1) + 100 * self.restarts[i]
        return self.c.start_actor(i, ENV_ID, seed=seed, num_envs=ENVS_PER_ACTOR, extra=["--log-every", "20"])

    def step(self) -> int:
        rows = books.jsonl(self.run_dir / "metrics.jsonl")
        return rows[-1]["global_step"] if rows else 0

    def wait(self, seconds: float) -> bool:
        """Sleeps up to ``seconds``; False as soon as the learner has exited (finished or failed)."""
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            if self.learner.poll() is not None:
                return False
            time.sleep(0.2)
        return True

    def finish(self) -> None:
        code = self.learner.wait(timeout=self.a.timeout)
        if code != 0:
            raise RuntimeError(f"learner exited {code}:\n{self.c.log('learner').read_text()[-3000:]}")
        for p in self.actors:
            p.wait(timeout=60)

    # ------------------------------------------------------------------ faults

    def actor_kill(self, rng: random.Random) -> dict:
        i = rng.randrange(len(self.actors))
        self.actors[i].send_signal(signal.SIGKILL)
        self.actors[i].wait()
        down = rng.uniform(1, 6)
        time.sleep(down)
        self.restarts[i] += 1
        self.actors[i] = self.start_actor(i)
        return {"actor": self.c.actor_ids[i], "down_s": round(down, 2)}

    def learner_kill(self, rng: random.Random) -> dict:
        self.learner.send_signal(signal.SIGKILL)
        self.learner.wait()
        folder = self.run_dir / "checkpoints"
        checkpoint = max(int(d.name) for d in folder.iterdir() if d.name.isdigit())
        down = rng.uniform(1, 5)
        time.sleep(down)
        self.learner = self.c.start_learner(
            self.run_dir, "--resume", str(self.run_dir), "--total-steps", str(self.a.total_steps)
        )
        return {"resumed_from_iteration": checkpoint, "down_s": round(down, 2)}

    def link_down(self, rng: random.Random) -> dict:
        host = rng.choice([f"actor{i}" for i in range(len(self.actors))] + ["learner"])
        down = rng.uniform(2, 8)
        self.lab.outage(host, down)
        return {"host": host, "down_s": round(down, 2)}

    def has_checkpoint(self) -> bool:
        folder = self.run_dir / "checkpoints"
        return folder.exists() and any(d.name.isdigit() for d in folder.iterdir())


def inject(run: Run, a) -> list:
    rng = random.Random(a.fault_seed)
    faults, start, kinds = [], time.monotonic(), []
    while run.wait(rng.uniform(a.min_gap, a.max_gap)):
        at = run.step()
        if at >= a.quiet_after * a.total_steps:
            break
        if not kinds:  # rounds of the three kinds in a shuffled order: none left out by chance
            kinds = rng.sample(KINDS, len(KINDS))
        kind = kinds.pop()
        if kind == "learner_kill" and not run.has_checkpoint():
            kind = "actor_kill"
        t = round(time.monotonic() - start, 1)
        detail = getattr(run, kind)(rng)
        faults.append({"kind": kind, "t_s": t, "global_step": at, **detail})
        print(f"fault {len(faults)}: {faults[-1]}", flush=True)
    return faults


def consistency(run: Run, faults: list) -> dict:
    """The checks, each with its outcome: the books audit, the budget reached and evaluated, one
    resume per learner kill, no malformed message, every actor present after its last restart."""
    rows, batches, problems = books.audit(run.run_dir, run.c.actor_ids)
    final = books.jsonl(run.run_dir / "metrics.jsonl")[-1]
    evaluation = json.loads((run.run_dir / "eval.json").read_text())
    resumes = run.c.log("learner").read_text().count("resuming from")
    kills = sum(f["kind"] == "learner_kill" for f in faults)
    last_version = batches[-1]["policy_version"]
    late = {
        a: max((ch["version"] for b in batches for ch in b["chunks"] if ch["actor"] == a), default=-1)
        for a in run.c.actor_ids
    }
    checks = {
        "books_audit": {
            "ok": not problems,
            "problems": problems[:20],
            "what": "global_step = sum of the accepted chunks' steps (batches.jsonl) at every iteration; "
            "versions 0..n-1 each trained once on chunks of that version, at most one per actor; "
            "checkpoints strictly increasing and equal to the metrics at their iteration",
        },
        "budget_reached": {
            "ok": final["global_step"] >= run.a.total_steps and evaluation["global_step"] == final["global_step"],
            "global_step": final["global_step"],
            "eval_global_step": evaluation["global_step"],
        },
        "one_resume_per_learner_kill": {"ok": resumes == kills, "resumes": resumes, "learner_kills": kills},
        "no_invalid_messages": {
            "ok": final.get("ingest/invalid", 0) == 0,
            "ingest/invalid": final.get("ingest/invalid"),
            "ingest/refused": final.get("ingest/refused"),
            "ingest/stale": final.get("ingest/stale"),
        },
        "every_actor_back_by_the_end": {
            "ok": all(v >= last_version - 3 for v in late.values()),
            "last_version_per_actor": late,
            "last_version": last_version,
        },
    }
    return {"ok": all(c["ok"] for c in checks.values()), "checks": checks, "iterations": len(rows)}


def train(a, seed: int, chaos: bool) -> dict:
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(tmp)
        hosts = ["router", "learner"] + [f"actor{i}" for i in range(a.actors)]
        with netns.Lab(hosts) as lab:
            t0 = time.monotonic()
            run = Run(lab, work, a, seed)
            faults = inject(run, a) if chaos else []
            run.finish()
            wall = time.monotonic() - t0
            evaluation = json.loads((run.run_dir / "eval.json").read_text())
            return {
                "seed": seed,
                "wall_s": round(wall, 1),
                "final_return": round(evaluation["mean"], 3),
                "eval_returns": [round(r, 2) for r in evaluation["returns"]],
                "faults": faults,
                "consistency": consistency(run, faults),
            }


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="chaos.py", description=__doc__.split("\n\n")[0])
    ap.add_argument("--actors", type=int, default=2)
    ap.add_argument("--seeds", type=int, nargs="+", default=[1, 2, 3], help="training seeds, each run both ways")
    ap.add_argument("--fault-seed", type=int, default=7)
    ap.add_argument("--total-steps", type=int, default=1_000_000)
    ap.add_argument("--min-gap", type=float, default=15.0)
    ap.add_argument("--max-gap", type=float, default=35.0)
    ap.add_argument("--min-faults", type=int, default=6, help="a disturbed run with fewer faults fails the rule")
    ap.add_argument("--quiet-after", type=float, default=0.85, help="share of the budget after which no fault starts")
    ap.add_argument("--timeout", type=float, default=3600)
    ap.add_argument("--fresh", action="store_true", help="ignore the runs already in bench/results/chaos.json")
    add_program_args(ap)
    a = ap.parse_args(argv)
    if not lab_ready():
        return 1
    done = {} if a.fresh else recorded(a)
    for seed in a.seeds:
        for chaos in (False, True):
            key = f"{seed}/{'disturbed' if chaos else 'undisturbed'}"
            if key not in done:
                print(f"==> {key}", flush=True)
                done[key] = train(a, seed, chaos=chaos)
                write(a, done)
    figures = write(a, done)
    return 0 if figures["rule_ok"] else 1


def setup(a) -> dict:
    return {
        "env": ENV_ID,
        "total_steps": a.total_steps,
        "actors": a.actors,
        "envs_per_actor": ENVS_PER_ACTOR,
        "fault_seed": a.fault_seed,
    }


def recorded(a) -> dict:
    """The runs of an earlier (interrupted) invocation with the same setup."""
    path = ROOT / "bench" / "results" / "chaos.json"
    try:
        figures = json.loads(path.read_text())["figures"]
    except (OSError, ValueError, KeyError):
        return {}
    if figures.get("setup") != setup(a):
        return {}
    return dict(figures.get("runs", {}))


def write(a, done: dict) -> dict:
    per_seed, rule_ok = {}, None
    for seed in a.seeds:
        u, d = done.get(f"{seed}/undisturbed"), done.get(f"{seed}/disturbed")
        per_seed[str(seed)] = {
            "undisturbed": u and u["final_return"],
            "disturbed": d and d["final_return"],
            "faults": d and dict(Counter(f["kind"] for f in d["faults"])),
            "n_faults": d and len(d["faults"]),
        }
    complete = all(v["undisturbed"] is not None and v["disturbed"] is not None for v in per_seed.values())
    check = None
    if complete and len(a.seeds) >= 2:
        und = [v["undisturbed"] for v in per_seed.values()]
        dis = [v["disturbed"] for v in per_seed.values()]
        std = statistics.stdev(und)
        each = {s: abs(v["disturbed"] - v["undisturbed"]) <= 2 * std for s, v in per_seed.items()}
        enough = {s: v["n_faults"] >= a.min_faults for s, v in per_seed.items()}
        mean_ok = statistics.mean(dis) >= 0.9 * statistics.mean(und)
        check = {
            "undisturbed_std": round(std, 3),
            "within_2_std": each,
            "mean_undisturbed": round(statistics.mean(und), 3),
            "mean_disturbed": round(statistics.mean(dis), 3),
            "mean_ratio_ok": mean_ok,
            "enough_faults": enough,
        }
        rule_ok = all(each.values()) and mean_ok and all(enough.values())
    consistent = all(r["consistency"]["ok"] for r in done.values())
    rule_ok = None if rule_ok is None else bool(rule_ok and consistent)
    figures = {
        "env": ENV_ID,
        "setup": setup(a),
        "per_seed": per_seed,
        "rule": RULE,
        "rule_check": check,
        "rule_ok": rule_ok,
        "counters_consistent": consistent if done else None,
        "consistency": {k: r["consistency"] for k, r in done.items()},
        "runs": done,
    }
    write_result(
        "chaos",
        figures,
        notes=(
            f"configs/hopper-m1.toml (CleanRL PPO, batch 2048) with {a.actors} actor hosts x {ENVS_PER_ACTOR} envs, "
            "checkpoint every 10 iterations, on deploy/multihost (router, learner and actors in their own network "
            f"namespaces, TLS + ACL, zenoh lease {LEASE_MS} ms). final_return = mean of the final deterministic "
            "evaluation (eval.json, 10 episodes). A sync run with faults is not the same computation as without "
            "(partial batches while an actor is missing, chunks refused after a resume), so the comparison is "
            "statistical, against the spread of the undisturbed seeds. rule_ok is null until every run is in."
        ),
    )
    return figures


if __name__ == "__main__":
    sys.exit(main())
