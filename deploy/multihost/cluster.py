"""valex across the hosts of a namespace lab (netns.py): a router host, a learner host and one host
per actor, with a test CA and a certificate per participant (deploy/certs/make-certs.sh), zenoh
configs with TLS, mutual authentication and access control (deploy/zenoh/make-config.py), and
the programs started on their hosts. tests/test_multihost.py drives faults through it.

As a program (root): one secured training across the lab, then everything torn down.

  python3 deploy/multihost/cluster.py [--actors N] [--config FILE] [--total-steps S] [--keep DIR]
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import tomllib

sys.path.insert(0, str(Path(__file__).resolve().parent))
import netns  # noqa: E402

ROOT = Path(__file__).resolve().parents[2]
PORT = 7447


class Cluster:
    """Hosts `router`, `learner`, `actor0` … on ``lab``; actor i is `actor-<i>` (its certificate's CN).
    With ``learner_routes`` the learner is the router (the default topology: its session enforces
    TLS and the ACL, and the router host stays idle); otherwise `valex-learner router` on the
    router host plays zenohd and the learner is its client. ``extra`` names more actor
    certificates (and ACL entries) that no actor host uses, for clients a test plays itself.
    ``lease_ms`` shortens zenoh's lease (default 10 s) so that a short outage drops sessions and
    exercises reconnection."""

    def __init__(
        self,
        lab: netns.Lab,
        workdir: Path,
        run: str,
        actors: int,
        learner_bin: Path,
        python: Path,
        extra: tuple = (),
        lease_ms: int | None = None,
        learner_routes: bool = False,
    ):
        self.lab, self.dir, self.run = lab, Path(workdir), run
        self.learner_bin, self.python = Path(learner_bin), Path(python)
        self.actor_ids = [f"actor-{i}" for i in range(actors)]
        self.certs = self.dir / "certs"
        self.env = {**os.environ, "PYTHONPATH": str(ROOT / "actor-py"), "RUST_LOG": "info,zenoh=warn"}
        self.learner_routes = learner_routes
        router = "learner" if learner_routes else "router"
        self.endpoint = f"tls/{lab.ip(router)}:{PORT}"
        subprocess.run(
            [
                "bash",
                str(ROOT / "deploy/certs/make-certs.sh"),
                str(self.certs),
                f"router=router,IP:{lab.ip('router')}",
                f"learner=learner,IP:{lab.ip('learner')}",
                *[f"actor={a}" for a in self.actor_ids + list(extra)],
            ],
            check=True,
            capture_output=True,
        )
        make = [sys.executable, str(ROOT / "deploy/zenoh/make-config.py")]
        lease = ["--lease-ms", str(lease_ms)] if lease_ms else []
        subprocess.run(
            [
                *make,
                "router",
                "--certs",
                str(self.certs),
                "--name",
                router,
                "--run",
                run,
                "--actors",
                *self.actor_ids,
                *extra,
                *([] if learner_routes else ["--learner", "learner"]),
                *lease,
                "-o",
                str(self.config(router)),
            ],
            check=True,
        )
        for name in [*([] if learner_routes else ["learner"]), *self.actor_ids, *extra]:
            subprocess.run(
                [*make, "client", "--certs", str(self.certs), "--name", name, *lease, "-o", str(self.config(name))],
                check=True,
            )

    def config(self, name: str) -> Path:
        return self.dir / f"{name}.json5"

    def log(self, name: str) -> Path:
        return self.dir / f"{name}.log"

    def start_router(self) -> subprocess.Popen:
        """Starts the router and waits until it listens: a learner in client mode gives up at once
        when no router answers (actors retry)."""
        p = self.lab.start(
            "router",
            [self.learner_bin, "router", "--zenoh-config", self.config("router"), "--listen", f"tls/0.0.0.0:{PORT}"],
            self.log("router"),
            env=self.env,
        )
        wait_for("the router", lambda: "listening on" in self.log("router").read_text(), 30, [p])
        return p

    def start_learner(self, run_dir: Path, *args: str) -> subprocess.Popen:
        """`valex-learner train`, as the router or as its client; ``args`` choose config or --resume."""
        net = (
            ["--listen", f"tls/0.0.0.0:{PORT}"]
            if self.learner_routes
            else ["--zenoh-mode", "client", "--connect", self.endpoint]
        )
        return self.lab.start(
            "learner",
            [self.learner_bin, "train", *args, "--run-dir", run_dir, *net, "--zenoh-config", self.config("learner")],
            self.log("learner"),
            env=self.env,
            cwd=ROOT,
        )

    def start_actor(
        self, i: int, env_id: str, seed: int | None = None, num_envs: int = 2, extra=()
    ) -> subprocess.Popen:
        """Actor i on its host; ``extra`` appends valex-actor flags (e.g. ``--weights-log``)."""
        a = self.actor_ids[i]
        return self.lab.start(
            f"actor{i}",
            [
                self.python,
                "-m",
                "valex.actor",
                "--env",
                env_id,
                "--num-envs",
                num_envs,
                "--connect",
                self.endpoint,
                "--zenoh-config",
                self.config(a),
                "--run",
                self.run,
                "--actor-id",
                a,
                "--seed",
                1000 * (i + 1) if seed is None else seed,
                "--timeout",
                "120",
                "--log-every",
                "1",
                *extra,
            ],
            self.log(a),
            env=self.env,
        )


def wait_for(what: str, cond, timeout: float, procs=(), poll: float = 0.1) -> None:
    """Polls ``cond`` every ``poll`` s until true; fails after ``timeout`` s or as soon as one of
    ``procs`` exits."""
    end = time.monotonic() + timeout
    while not cond():
        for p in procs:
            if p.poll() is not None:
                raise AssertionError(f"{what}: {p.args[4:6]} exited with {p.returncode} first")
        if time.monotonic() > end:
            raise AssertionError(f"{what}: not within {timeout:g} s")
        time.sleep(poll)


def add_program_args(ap: argparse.ArgumentParser) -> None:
    """--learner-bin and --python, for every program that drives a lab (this one, bench/ops/chaos.py,
    bench/perf/scaling.py)."""
    ap.add_argument(
        "--learner-bin",
        type=Path,
        default=Path(os.environ.get("VALEX_LEARNER_BIN", ROOT / "target/release/valex-learner")),
    )
    ap.add_argument("--python", type=Path, default=ROOT / ".venv/bin/python")


def lab_ready() -> bool:
    """Says on stderr why no lab can be built here, or makes SIGTERM/SIGHUP tear the lab down."""
    why = netns.available()
    if why:
        print(f"error: {why}", file=sys.stderr)
        return False
    netns.teardown_on_signals()
    return True


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="cluster.py", description=__doc__.split("\n\n")[0])
    ap.add_argument("--actors", type=int, default=2, help="actor hosts (default 2)")
    ap.add_argument(
        "--config", type=Path, default=ROOT / "tests/configs/mountaincar-multihost.toml", help="learner preset"
    )
    ap.add_argument("--total-steps", type=int, default=8192)
    add_program_args(ap)
    ap.add_argument(
        "--keep",
        type=Path,
        help="folder for certificates, configs, logs and the run (default: a temporary one, deleted)",
    )
    a = ap.parse_args(argv)
    if not lab_ready():
        return 1
    with tempfile.TemporaryDirectory() as tmp:
        work = a.keep or Path(tmp)
        work.mkdir(parents=True, exist_ok=True)
        run = f"multihost-{os.getpid()}"
        hosts = ["router", "learner"] + [f"actor{i}" for i in range(a.actors)]
        with netns.Lab(hosts) as lab:
            c = Cluster(lab, work, run, a.actors, a.learner_bin, a.python)
            c.start_router()
            learner = c.start_learner(
                work / "run",
                "--config",
                str(a.config),
                "--name",
                run,
                "--set",
                f"rollout.actors={a.actors}",
                "--total-steps",
                str(a.total_steps),
            )
            env_id = tomllib.loads(a.config.read_text())["env"]["id"]
            for i in range(a.actors):
                c.start_actor(i, env_id)
            code = learner.wait()
            print(c.log("learner").read_text()[-2000:])
            print(
                f"learner exited {code}; certificates, configs and logs in {work}"
                if a.keep
                else f"learner exited {code}"
            )
            return code


if __name__ == "__main__":
    sys.exit(main())
