"""Hosts on one machine: a network namespace per host, each joined by a veth pair to a bridge in a
namespace of its own (the switch), with 10.77.0.<i>/24 addresses assigned here. Real TCP and TLS
flow between them; one host's link can be taken down and up again. Needs root and `ip` (iproute2).

Everything is torn down — processes killed, namespaces (and with them the links) deleted — when
the `Lab` context exits, on error and on Ctrl-C alike; :func:`teardown_on_signals` turns SIGTERM
and SIGHUP into the same exit. Namespaces are `valex-<tag>-<host>`, the tag random, so labs never
collide; `python3 netns.py clean` deletes those a SIGKILLed run left behind.
"""

from __future__ import annotations

import contextlib
import os
import secrets
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

SUBNET = "10.77.0"
ETC_NETNS = Path("/etc/netns")


def available() -> str | None:
    """Why a lab cannot be built here, or None if it can."""
    if os.geteuid() != 0:
        return "network namespaces need root"
    if shutil.which("ip") is None:
        return "`ip` (iproute2) is not on PATH"
    probe = f"valex-probe-{secrets.token_hex(3)}"
    r = subprocess.run(["ip", "netns", "add", probe], capture_output=True, text=True)
    if r.returncode != 0:
        return f"`ip netns add` fails: {r.stderr.strip()}"
    subprocess.run(["ip", "netns", "del", probe], capture_output=True)
    return None


def sh(*argv: str) -> None:
    r = subprocess.run(argv, capture_output=True, text=True)
    if r.returncode != 0:
        raise RuntimeError(f"{' '.join(argv)}: {r.stderr.strip()}")


class Lab:
    """Namespaced hosts on one bridge. ``hosts`` names them; host i gets 10.77.0.<i+1>."""

    def __init__(self, hosts: list[str]):
        self.tag = secrets.token_hex(3)
        self.hosts = list(hosts)
        self.switch = f"valex-{self.tag}-switch"
        self.procs: list[subprocess.Popen] = []
        self._made: list[str] = []

    def ns(self, host: str) -> str:
        return f"valex-{self.tag}-{host}"

    def ip(self, host: str) -> str:
        return f"{SUBNET}.{self.hosts.index(host) + 1}"

    def _port(self, host: str) -> str:
        return f"s{self.tag}{self.hosts.index(host)}"  # the switch side of the host's link (≤ 15 chars)

    def __enter__(self) -> Lab:
        try:
            for ns in [self.switch] + [self.ns(h) for h in self.hosts]:
                sh("ip", "netns", "add", ns)
                self._made.append(ns)
                sh("ip", "-n", ns, "link", "set", "lo", "up")
            sh("ip", "-n", self.switch, "link", "add", "br0", "type", "bridge")
            sh("ip", "-n", self.switch, "link", "set", "br0", "up")
            for h in self.hosts:
                sh(
                    "ip",
                    "link",
                    "add",
                    self._port(h),
                    "netns",
                    self.switch,
                    "type",
                    "veth",
                    "peer",
                    "name",
                    "eth0",
                    "netns",
                    self.ns(h),
                )
                sh("ip", "-n", self.switch, "link", "set", self._port(h), "master", "br0", "up")
                sh("ip", "-n", self.ns(h), "addr", "add", f"{self.ip(h)}/24", "dev", "eth0")
                sh("ip", "-n", self.ns(h), "link", "set", "eth0", "up")
        except BaseException:
            self.close()
            raise
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def close(self) -> None:
        """Kills every process started here (its whole process group), then deletes the namespaces."""
        for p in self.procs:
            if p.poll() is None:
                with contextlib.suppress(ProcessLookupError):
                    os.killpg(p.pid, signal.SIGKILL)
        for p in self.procs:
            with contextlib.suppress(subprocess.TimeoutExpired):
                p.wait(timeout=10)
        for ns in reversed(self._made):
            subprocess.run(["ip", "netns", "del", ns], capture_output=True)
            shutil.rmtree(ETC_NETNS / ns, ignore_errors=True)
        self._made.clear()

    def resolve(self, names: dict) -> None:
        """Names (name -> host) every host resolves to that host's address: each namespace's
        /etc/netns/<ns>/hosts, which `ip netns exec` binds over /etc/hosts (removed on close)."""
        lines = ["127.0.0.1 localhost"] + [f"{self.ip(h)} {name}" for name, h in names.items()]
        for h in self.hosts:
            d = ETC_NETNS / self.ns(h)
            d.mkdir(parents=True, exist_ok=True)
            (d / "hosts").write_text("\n".join(lines) + "\n")

    def start(
        self, host: str, argv: list, log: Path, env: dict | None = None, cwd: Path | None = None
    ) -> subprocess.Popen:
        """Runs ``argv`` on ``host`` in its own process group, stdout and stderr to ``log``."""
        with open(log, "ab") as out:
            p = subprocess.Popen(
                ["ip", "netns", "exec", self.ns(host), *map(str, argv)],
                stdout=out,
                stderr=subprocess.STDOUT,
                stdin=subprocess.DEVNULL,
                env=env,
                cwd=cwd,
                start_new_session=True,
            )
        self.procs.append(p)
        return p

    def run(self, host: str, argv: list, timeout: float = 60, env: dict | None = None) -> subprocess.CompletedProcess:
        return subprocess.run(
            ["ip", "netns", "exec", self.ns(host), *map(str, argv)],
            capture_output=True,
            text=True,
            timeout=timeout,
            env=env,
        )

    def link(self, host: str, up: bool) -> None:
        """Takes the host's link down (or up) at the switch: its packets go nowhere meanwhile."""
        sh("ip", "-n", self.switch, "link", "set", self._port(host), "up" if up else "down")

    def outage(self, host: str, seconds: float) -> None:
        self.link(host, False)
        try:
            time.sleep(seconds)
        finally:
            self.link(host, True)


def teardown_on_signals() -> None:
    """SIGTERM and SIGHUP raise SystemExit (Ctrl-C already raises KeyboardInterrupt), so the
    `with Lab(...)` block exits and tears down."""

    def leave(signum, frame):
        raise SystemExit(128 + signum)

    signal.signal(signal.SIGTERM, leave)
    signal.signal(signal.SIGHUP, leave)


def clean() -> int:
    """Deletes every `valex-*` namespace: what a SIGKILLed lab left (and any other lab's: run it alone)."""
    names = [
        line.split()[0]
        for line in subprocess.run(["ip", "netns", "list"], capture_output=True, text=True).stdout.splitlines()
        if line.startswith("valex-")
    ]
    for ns in names:
        for pid in subprocess.run(["ip", "netns", "pids", ns], capture_output=True, text=True).stdout.split():
            with contextlib.suppress(ProcessLookupError):
                os.kill(int(pid), signal.SIGKILL)
        subprocess.run(["ip", "netns", "del", ns], capture_output=True)
    print(f"deleted {len(names)} namespaces")
    return 0


if __name__ == "__main__":
    if sys.argv[1:] != ["clean"]:
        print("usage: netns.py clean   (delete valex-* namespaces left by a killed lab)", file=sys.stderr)
        sys.exit(0 if sys.argv[1:] in (["-h"], ["--help"]) else 2)
    sys.exit(clean())
