"""`valex serve-env` in a process of its own, for the tests that talk to it over loopback zenoh."""

import signal
import subprocess
import sys
import time
from pathlib import Path

import gymnasium as gym
from conftest import free_port

VALEX = Path(sys.executable).parent / "valex"


class Server:
    """`valex serve-env` in its own process on a free loopback port."""

    def __init__(self, env_id, name, *extra, endpoint=None, env=None):
        self.endpoint = endpoint or f"tcp/127.0.0.1:{free_port()}"
        self.name = name
        self.proc = subprocess.Popen(
            # `valex serve-env` without the rest of the CLI: the SB3 test runs where only that is installed
            [
                sys.executable,
                "-m",
                "valex.envserver",
                "--env",
                env_id,
                "--name",
                name,
                "--listen",
                self.endpoint,
                *extra,
            ],
            stderr=subprocess.PIPE,
            text=True,
            env=env,
        )
        self.log = []
        end = time.monotonic() + 60
        while not any("serving" in line for line in self.log):
            line = self.proc.stderr.readline()
            if not line and self.proc.poll() is not None or time.monotonic() > end:
                self.stop()
                raise RuntimeError(f"serve-env did not start: {''.join(self.log)}")
            self.log.append(line)

    def env(self, **kw):
        return gym.make("valex/Remote-v0", name=self.name, connect=self.endpoint, **kw)

    def stop(self):
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(10)
            except subprocess.TimeoutExpired:
                self.proc.kill()
        self.log.append(self.proc.stderr.read())
        return "".join(self.log)
