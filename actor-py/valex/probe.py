"""``valex probe``: the actor side of the transport self-check (``valex-learner probe``).

Sends a Hello and a Rollout of random data, then checks that the learner echoes the Rollout
byte-for-byte and answers with Weights derived from it (by publication and by query)."""

from __future__ import annotations

import os
import socket
import time

import numpy as np

from . import __version__
from . import protocol as p
from .protocol import keys
from .transport import get_one, open_session_retry, recv_timeout, reliable_publisher


def sample_messages(actor: str, seed: int = 0, t: int = 8, k: int = 2, d: int = 5, a: int = 2):
    rng = np.random.default_rng(seed)
    term = np.zeros((t, k), np.uint8)
    term[3, 0] = 1
    trunc = np.zeros((t, k), np.uint8)
    trunc[5, 1] = 1
    hello = p.Hello(
        actor,
        "probe",
        k,
        d,
        "",
        a,
        np.full(a, -1, np.float32),
        np.full(a, 1, np.float32),
        seed,
        socket.gethostname(),
        os.getpid(),
        f"valex {__version__} probe",
    )
    f32 = lambda *s: rng.standard_normal(s).astype(np.float32)  # noqa: E731
    rollout = p.Rollout(
        actor,
        0,
        41,
        t,
        k,
        d,
        a,
        f32(t + 1, k, d),
        f32(t, k, a),
        f32(t, k),
        rng.integers(0, 2, (t, k)).astype(np.uint8),
        np.abs(f32(t, k)),
        f32(t, k),
        term,
        trunc,
        f32(2, d),
    )
    return hello, rollout


def expected_weights(hello: p.Hello, rollout: p.Rollout) -> dict:
    obs = rollout.obs.reshape(-1, rollout.obs_dim).astype(np.float64)
    return {
        "version": rollout.chunk_seq + 1,
        "obs_dim": hello.obs_dim,
        "act_dim": hello.act_dim,
        "mean": obs.mean(0),
        "var": obs.var(0),
        "steps": rollout.t,
    }


class ProbeMismatch(ValueError):
    """The learner answered, but not with what the protocol makes of the probe's messages."""


def _expect(ok: bool, what: str) -> None:
    if not ok:
        raise ProbeMismatch(what)


def check_weights(w: p.Weights, exp: dict) -> None:
    _expect(w.version == exp["version"], f"Weights version {w.version}, expected {exp['version']}")
    dims = (w.obs_dim, w.act_dim)
    _expect(
        dims == (exp["obs_dim"], exp["act_dim"]), f"Weights dims {dims}, expected {(exp['obs_dim'], exp['act_dim'])}"
    )
    for name, got in (("mean", w.obs_norm.mean), ("var", w.obs_norm.var)):
        close = np.allclose(got, exp[name], rtol=1e-5, atol=1e-6)
        _expect(close, f"obs_norm.{name} {np.asarray(got)} differs from the Rollout's {exp[name]}")
    plan = w.plan
    _expect(
        plan.steps_per_chunk == exp["steps"] and plan.sync, f"rollout plan {plan}, expected {exp['steps']} steps, sync"
    )
    _expect(len(w.exploit.layers) == 1, f"πi has {len(w.exploit.layers)} layers, the probe's has 1")
    layer = w.exploit.layers[0]
    shape = (exp["act_dim"], exp["obs_dim"])
    _expect(layer.weight.shape == shape and not layer.weight.any(), f"πi's layer is not zeros of shape {shape}")
    _expect(w.method == p.Method.M1 and w.explore is None, f"method {w.method!r} with πe: the probe's is M1 without")


def run(connect, run_name: str = "probe", actor: str = "probe-actor", timeout_s: float = 30.0) -> None:
    keys.check_name("run", run_name)
    keys.check_name("actor", actor)
    session = open_session_retry(connect, timeout_s)
    try:
        echo_sub = session.declare_subscriber(f"valex/{run_name}/probe/echo")
        weights_sub = session.declare_subscriber(keys.weights(run_name))
        hello, rollout = sample_messages(actor)
        sent = p.encode(rollout)
        t0 = time.perf_counter()
        # The learner may still be starting: resend Hello until its echo of the Rollout arrives.
        echo = None
        while echo is None and time.perf_counter() - t0 < timeout_s:
            reliable_publisher(session, keys.hello(run_name, actor)).put(p.encode(hello))
            time.sleep(0.2)
            reliable_publisher(session, keys.rollout(run_name, actor)).put(sent)
            echo = recv_timeout(echo_sub, 1.0)
        if echo is None:
            raise TimeoutError(f"no answer from a learner at {list(connect)} within {timeout_s} s")
        rtt = time.perf_counter() - t0
        got = echo.payload.to_bytes()
        _expect(got == sent, "the learner's re-encoding of the Rollout differs from the bytes sent")
        exp = expected_weights(hello, rollout)
        sample = recv_timeout(weights_sub, timeout_s)
        if sample is None:
            raise TimeoutError("the echo arrived but the published Weights did not")
        published = p.decode(sample.payload.to_bytes(), p.Weights)
        check_weights(published, exp)
        queried = get_one(session, keys.weights(run_name), timeout_s)
        if queried is None:
            raise TimeoutError("the learner's weights queryable did not answer")
        check_weights(p.decode(queried, p.Weights), exp)
        print(
            f"probe: Rollout ({len(sent)} bytes) echoed byte-for-byte; Weights v{published.version} "
            f"checked (published and queried); round trip {rtt * 1e3:.0f} ms"
        )
    finally:
        session.close()
