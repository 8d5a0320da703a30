"""A fake learner for actor tests: a zenoh router session on a loopback port that serves Weights
(queryable and publications), sends Control, and collects what actors send."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import numpy as np
import zenoh
from conftest import ROOT

from valex import protocol as p
from valex.protocol import keys
from valex.transport import recv_timeout, reliable_publisher


def router(port: int) -> zenoh.Session:
    conf = zenoh.Config()
    conf.insert_json5("mode", json.dumps("router"))
    conf.insert_json5("listen/endpoints", json.dumps([f"tcp/127.0.0.1:{port}"]))
    conf.insert_json5("scouting/multicast/enabled", "false")
    return zenoh.open(conf)


def random_policy(rng, d: int, a: int, hidden: int = 8, log_std: float = -0.5) -> p.PolicyParams:
    def dense(i, o, act):
        return p.Dense(
            i,
            o,
            act,
            rng.normal(0, 1 / np.sqrt(i), (o, i)).astype(np.float32),
            rng.normal(0, 0.1, o).astype(np.float32),
        )

    return p.PolicyParams(
        [
            dense(d, hidden, p.Activation.TANH),
            dense(hidden, hidden, p.Activation.RELU),
            dense(hidden, a, p.Activation.IDENTITY),
        ],
        (log_std + rng.normal(0, 0.2, a)).astype(np.float32),
    )


def make_weights(
    rng,
    version: int,
    d: int,
    a: int,
    low,
    high,
    method=p.Method.M2,
    lam: float = 0.5,
    steps: int = 16,
    sync: bool = True,
) -> p.Weights:
    norm = p.ObsNorm(rng.normal(0, 0.1, d).astype(np.float32), rng.uniform(0.5, 2.0, d).astype(np.float32), 1e-8, 10.0)
    return p.Weights(
        version,
        method,
        lam,
        1,
        d,
        a,
        np.asarray(low, np.float32),
        np.asarray(high, np.float32),
        norm,
        p.RolloutPlan(steps, sync),
        random_policy(rng, d, a),
        None if method == p.Method.M1 else random_policy(rng, d, a, log_std=0.0),
    )


class FakeLearner:
    def __init__(self, session: zenoh.Session, run: str):
        self.session, self.run = session, run
        self.current: bytes | None = None
        self.sent: dict[int, p.Weights] = {}
        self.hello = session.declare_subscriber(f"valex/{run}/hello/*")
        self.rollout = session.declare_subscriber(f"valex/{run}/rollout/*")
        self.episode = session.declare_subscriber(f"valex/{run}/episode/*")
        self.weights_pub = reliable_publisher(session, keys.weights(run))
        self.control_pub = reliable_publisher(session, keys.control(run))
        self.queryable = session.declare_queryable(keys.weights(run), self._on_query)

    def _on_query(self, query):
        if self.current is not None:
            query.reply(query.key_expr, self.current)

    def serve(self, w: p.Weights, publish: bool = True) -> None:
        """Makes ``w`` the queryable's answer and (by default) publishes it."""
        self.sent[w.version] = w
        self.current = p.encode(w)
        if publish:
            self.weights_pub.put(self.current)

    def control(self, command, target=None) -> None:
        self.control_pub.put(p.encode(p.Control(target, command)))

    def next(self, sub, cls, timeout: float = 10.0):
        s = recv_timeout(sub, timeout)
        return None if s is None else p.decode(s.payload.to_bytes(), cls)

    def drain(self, sub, cls, settle: float = 0.3) -> list:
        out = []
        while (m := self.next(sub, cls, settle)) is not None:
            out.append(m)
        return out

    def close(self) -> None:
        for x in (self.queryable, self.hello, self.rollout, self.episode, self.weights_pub, self.control_pub):
            x.undeclare()


def actor_env() -> dict:
    """This worktree's package first on the path, whatever the venv has installed."""
    return dict(os.environ, PYTHONPATH=os.pathsep.join([str(ROOT / "actor-py"), os.environ.get("PYTHONPATH", "")]))


def start_actor(port: int, run: str, *args: str) -> subprocess.Popen:
    """The real program, as its own process (never fork after zenoh: docs/design.md §7)."""
    env = actor_env()
    return subprocess.Popen(
        [sys.executable, "-m", "valex.actor", "--connect", f"tcp/127.0.0.1:{port}", "--run", run, "--quiet", *args],
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )


def wait_exit(proc: subprocess.Popen, timeout: float = 15.0):
    try:
        out, err = proc.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        proc.kill()
        out, err = proc.communicate()
        raise AssertionError(f"actor did not exit within {timeout} s; stderr:\n{err}") from None
    return proc.returncode, err
