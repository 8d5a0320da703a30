"""valex.sbatch under a real Slurm: brings up a one-node cluster from Debian's packages
(deploy/slurm/local-cluster.sh: munged, MariaDB + slurmdbd, slurmctld, slurmd), submits
`sbatch --wait deploy/slurm/valex.sbatch CONFIG`, reads the job's state and exit code from
`sacct` and the steps trained from the run's own metrics.jsonl (the budget from its resolved
config.toml), and writes bench/results/slurm.json. Root; packages: local-cluster.sh install.

  python3 bench/ops/slurm.py [--config deploy/slurm/hopper-smoke.toml] [--keep DIR]
"""

from __future__ import annotations

import argparse
import json
import os
import shlex
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import tomllib

sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "bench"))
from common import ROOT, free_port, write_result  # noqa: E402

CLUSTER = ROOT / "deploy/slurm/local-cluster.sh"
SBATCH = "deploy/slurm/valex.sbatch"
TERMINAL = {"COMPLETED", "FAILED", "CANCELLED", "TIMEOUT", "OUT_OF_MEMORY", "NODE_FAIL", "PREEMPTED"}


def sacct(job: str, env: dict, ns: list, timeout: float = 60) -> dict:
    """The job's accounting row once slurmdbd has its final state (it is sent after the job ends)."""
    end = time.monotonic() + timeout
    while True:
        out = subprocess.run(
            [*ns, "sacct", "-j", job, "-X", "-n", "-P", "-o", "JobID,State,ExitCode,Elapsed,NNodes"],
            env=env,
            capture_output=True,
            text=True,
        ).stdout.strip()
        if out:
            jobid, state, exit_code, elapsed, nnodes = out.splitlines()[0].split("|")
            if state.split()[0] in TERMINAL:
                return {
                    "jobid": jobid,
                    "state": state,
                    "exit_code": exit_code,
                    "elapsed": elapsed,
                    "nodes": int(nnodes),
                }
        if time.monotonic() > end:
            raise RuntimeError(f"sacct -j {job}: no final state within {timeout:g} s (last: {out!r})")
        time.sleep(0.5)


def run_figures(run_dir: Path) -> dict:
    """Steps trained (the last metrics row) and the budget, both from the run's own files."""
    rows = [json.loads(line) for line in (run_dir / "metrics.jsonl").read_text().splitlines()]
    batches = (run_dir / "batches.jsonl").read_text().splitlines()
    config = tomllib.loads((run_dir / "config.toml").read_text())
    evaluation = json.loads((run_dir / "eval.json").read_text()) if (run_dir / "eval.json").exists() else None
    return {
        "steps": rows[-1]["global_step"],
        "total_steps": config["run"]["total_steps"],
        "iterations": len(rows),
        "actors": config["rollout"]["actors"],
        # <node>-<i> as valex.sbatch names them: where the actors ran.
        "actor_ids": sorted({ch["actor"] for line in batches for ch in json.loads(line)["chunks"]}),
        "eval": evaluation,
    }


def run_job(work: Path, config: str, nodes: int, lab=None) -> dict:
    """Brings a cluster up in ``work`` (one node, or one per namespace of ``lab``), runs the job
    on ``nodes`` nodes to its end, takes the cluster down; returns the job's figures."""
    cluster = work / "cluster"
    env = {**os.environ, "SLURM_CONF": str(cluster / "slurm.conf")}
    ns = []
    if lab is not None:
        env["SLURM_NETNS"] = " ".join(f"{lab.ns(h)}:{lab.ip(h)}" for h in lab.hosts)
        ns = ["ip", "netns", "exec", lab.ns(lab.hosts[0])]  # clients reach the controller from n0
    up = subprocess.run(["bash", CLUSTER, "up", cluster], capture_output=True, text=True, env=env)
    if up.returncode != 0:
        raise RuntimeError(f"local-cluster.sh up failed:\n{up.stdout}{up.stderr}")
    run = f"slurm-{os.getpid()}-{nodes}"
    try:
        cmd = [
            "sbatch",
            "--wait",
            "--parsable",
            f"--nodes={nodes}",
            f"--output={work}/job-%j.out",
            f"--export=ALL,RUN={run},VALEX_PORT={free_port()}",
            SBATCH,
            config,
        ]
        print("+", shlex.join(cmd), flush=True)
        t0 = time.time()
        job = subprocess.run(ns + cmd, cwd=ROOT, env=env, capture_output=True, text=True)
        wall = time.time() - t0
        job_id = job.stdout.strip().split(";")[0]
        if not job_id:
            raise RuntimeError(f"sbatch gave no job id:\n{job.stdout}{job.stderr}")
        acct = sacct(job_id, env, ns)
        print((work / f"job-{job_id}.out").read_text()[-3000:])
        return {
            "exit": job.returncode,
            "state": acct["state"],
            "sacct": acct,
            # sbatch --wait polls the job's state at growing intervals: its wall time exceeds sacct's Elapsed.
            "wall_s": round(wall, 1),
            "sbatch_command": shlex.join(["sbatch", "--wait", f"--nodes={nodes}", SBATCH, config]),
            **run_figures(ROOT / "runs" / run),
        }
    finally:
        subprocess.run(["bash", CLUSTER, "down", cluster], capture_output=True, env=env)
        if (ROOT / "runs" / run).exists():
            shutil.move(ROOT / "runs" / run, work / run)  # out of the checkout, deleted with work


def multi_node(work: Path, config: str, nodes: int) -> dict:
    """The same job on ``nodes`` nodes n0, n1, ..., one slurmd per network namespace."""
    sys.path.insert(0, str(ROOT / "deploy" / "multihost"))
    import netns

    why = netns.available()
    if why:
        return {"ran": False, "reason": why}
    hosts = [f"n{i}" for i in range(nodes)]
    with netns.Lab(hosts) as lab:
        lab.resolve({h: h for h in hosts})
        return {"ran": True, "nodes": nodes, **run_job(work, config, nodes, lab)}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="slurm.py", description=__doc__.split("\n\n")[0])
    ap.add_argument("--config", default="deploy/slurm/hopper-smoke.toml", help="preset, relative to the checkout")
    ap.add_argument("--nodes", type=int, default=3, help="nodes of the multi-node run (namespaces); 1: none")
    ap.add_argument("--keep", type=Path, help="keep the clusters' folders (configs, logs) and the runs here")
    ap.add_argument("--out", type=Path, help="results file (default bench/results/slurm.json)")
    a = ap.parse_args(argv)
    if os.geteuid() != 0 or shutil.which("sbatch") is None:
        print(f"error: needs root and Slurm's packages (sudo {CLUSTER.relative_to(ROOT)} install)", file=sys.stderr)
        return 1
    with tempfile.TemporaryDirectory(prefix="valex-slurm-") as tmp:
        work = a.keep or Path(tmp)
        figures = run_job(work / "one-node", a.config, 1)
        figures["slurm_version"] = subprocess.run(["slurmd", "-V"], capture_output=True, text=True).stdout.strip()
        if a.nodes > 1:
            try:
                figures["multi_node"] = multi_node(work / "multi-node", a.config, a.nodes)
            except Exception as e:  # recorded: the one-node figures stand on their own
                figures["multi_node"] = {"ran": False, "reason": f"{type(e).__name__}: {e}"[-3000:]}
    ok = figures["exit"] == 0 and figures["state"] == "COMPLETED" and figures["steps"] == figures["total_steps"]
    write_result(
        "slurm",
        figures,
        notes="One-node cluster (munged, MariaDB + slurmdbd, slurmctld, slurmd from Debian bookworm, "
        "proctrack/linuxproc, no systemd) on this machine: router, learner and the actors of "
        "valex.sbatch on one node over TLS with the ACL. multi_node: the same job with one slurmd "
        "per network namespace (n0: controller, router, learner; the others: 2 actors each). "
        "steps: the last metrics.jsonl row; total_steps: the run's config.toml.",
        path=a.out,
    )
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
