"""Zenoh clients that tests/test_multihost.py runs inside a lab host (the router is reachable only
from there). Each prints one JSON object on stdout.

  connect   CONFIG ENDPOINT                 try to open a session: {"connected": bool, "error": str}
  inject    CONFIG ENDPOINT RUN ID          bad messages on ID's own rollout / episode keys
  intrude   CONFIG ENDPOINT RUN ID WATCHER  as ID, well-formed messages on actor-0's keys and on the
                                            weights and control keys; WATCHER's session (another
                                            certificate) reports what reached it, and whether
                                            the learner's weights queryable answers it
"""

from __future__ import annotations

import json
import struct
import sys
import time

import numpy as np
import zenoh

from valex import protocol as p
from valex.protocol import keys
from valex.transport import get_one, open_session

MARKER_SEQ = 10**9  # chunk_seq of every chunk an intruder forges: never a real one
MARKER = b"VALX-INTRUDER"


def rollout(
    actor: str, version: int = 0, seq: int = MARKER_SEQ, obs_dim: int = 2, act_dim: int = 1, t: int = 4, k: int = 2
) -> p.Rollout:
    """A well-formed chunk of MountainCarContinuous's shape (obs 2, act 1)."""
    f = np.float32
    return p.Rollout(
        actor,
        version,
        seq,
        t,
        k,
        obs_dim,
        act_dim,
        np.zeros((t + 1) * k * obs_dim, f),
        np.zeros(t * k * act_dim, f),
        np.zeros(t * k, f),
        np.zeros(t * k, np.uint8),
        np.zeros(t * k, f),
        np.zeros(t * k, f),
        np.zeros(t * k, np.uint8),
        np.zeros(t * k, np.uint8),
        np.zeros((0,), f),
    )


def bad_messages(actor: str) -> dict:
    """One payload per refusal reason (the learner's `ingest/invalid_<reason>`), plus a chunk of
    the wrong spaces, which decodes and is refused by the run (`ingest/refused`)."""
    good = p.encode(rollout(actor))
    nan = rollout(actor)
    nan.rewards[3] = np.nan
    shape = rollout(actor)
    shape.obs = shape.obs[:-1]
    return {
        "bad_magic": b"garbage that is not a valex message",
        "short_header": good[:5],
        "malformed": good[: len(good) // 2],
        "too_large": good + bytes(p.DEFAULT_MAX_PAYLOAD),
        "unsupported_version": good[:4] + struct.pack("<H", p.PROTOCOL_VERSION + 1) + good[6:],
        "non_finite": p.encode(nan),
        "shape": p.encode(shape),
        "invalid": p.encode(rollout("actor-0")),  # names another actor than the key's
        "refused": p.encode(rollout(actor, obs_dim=3)),
    }


def session(config: str, endpoint: str) -> zenoh.Session:
    return open_session([endpoint], config_file=config)


ROUTE_TIMEOUT_S = 60.0  # generous ceilings: these wait for events, a slow machine only waits longer


def wait_for_route(s: zenoh.Session, key: str) -> None:
    """Waits until a publisher on ``key`` has a matching subscriber (the learner's), so what is
    published next is routed instead of dropped for want of a route."""
    pub = s.declare_publisher(key)
    end = time.monotonic() + ROUTE_TIMEOUT_S
    while not pub.matching_status.matching:
        if time.monotonic() > end:
            raise SystemExit(f"no subscriber matched {key} within {ROUTE_TIMEOUT_S:g} s")
        time.sleep(0.01)
    pub.undeclare()


def barrier(s: zenoh.Session, run: str) -> None:
    """A round trip to the learner's weights queryable: on each link the reply travels behind what
    this session sent before it (one priority, one FIFO), so on its return the learner has
    received every earlier message of this session."""
    if query_weights(s, run) is None:
        raise SystemExit(f"the learner's weights queryable did not answer within {ROUTE_TIMEOUT_S:g} s")


def query_weights(s: zenoh.Session, run: str):
    """The weights queryable's reply, asked again every 5 s up to ROUTE_TIMEOUT_S: a query lost
    with a TLS link that failed (zenoh#2557) is never answered, and zenoh waits out its timeout."""
    end = time.monotonic() + ROUTE_TIMEOUT_S
    while time.monotonic() < end:
        reply = get_one(s, keys.weights(run), 5.0)
        if reply is not None:
            return reply
    return None


def put_all(s: zenoh.Session, run: str, items) -> None:
    for key, payload in items:
        pub = s.declare_publisher(key, congestion_control=zenoh.CongestionControl.BLOCK)
        pub.put(payload)
        pub.undeclare()
    barrier(s, run)


def main(argv) -> dict:
    cmd, config, endpoint, *rest = argv
    if cmd == "connect":
        try:
            session(config or None, endpoint).close()
            return {"connected": True, "error": ""}
        except ConnectionError as e:
            return {"connected": False, "error": str(e)}
    run, me = rest[0], rest[1]
    if cmd == "inject":
        s = session(config, endpoint)
        wait_for_route(s, keys.rollout(run, me))
        wait_for_route(s, keys.episode(run, me))
        msgs = bad_messages(me)
        # A chunk the learner would train on if it came from a registered actor: the run's spaces
        # and the version it is collecting. This client never sent a Hello.
        current = p.decode(query_weights(s, run), p.Weights).version
        msgs["unregistered"] = p.encode(rollout(me, version=current, seq=0))
        ep = p.EpisodeStats(me, 0, 0, float("nan"), 10, None, 1.0, None)
        put_all(s, run, [(keys.rollout(run, me), b) for b in msgs.values()] + [(keys.episode(run, me), p.encode(ep))])
        s.close()
        return {"sent": list(msgs) + ["episode non_finite"]}
    if cmd == "intrude":
        watcher = session(rest[2], endpoint)
        victim = "actor-0"
        forged_stop = p.encode(p.Control(victim, p.Stop()))  # the learner's own Stop targets everyone
        seen = {"marker": 0, "forged_stop": 0}

        def on_weights(sample):
            seen["marker"] += sample.payload.to_bytes() == MARKER

        def on_control(sample):
            seen["forged_stop"] += sample.payload.to_bytes() == forged_stop

        subs = [
            watcher.declare_subscriber(keys.weights(run), on_weights),
            watcher.declare_subscriber(keys.control(run), on_control),
        ]
        barrier(watcher, run)  # its subscriptions reached the router before this reply left it
        s = session(config, endpoint)
        wait_for_route(s, keys.rollout(run, me))
        hello = p.Hello(
            victim, "Evil-v0", 1, 2, "", 1, np.array([-1], np.float32), np.array([1], np.float32), 0, "x", 1, "x"
        )
        forged = [(keys.rollout(run, victim), p.encode(rollout(victim, version=v))) for v in range(64)]
        put_all(
            s,
            run,
            forged
            + [
                (keys.rollout(run, victim), b"garbage on another actor's key"),
                (keys.hello(run, victim), p.encode(hello)),
                (keys.episode(run, victim), p.encode(p.EpisodeStats(victim, 0, 0, 1e9, 1, None, 1.0, None))),
                (keys.weights(run), MARKER),
                (keys.control(run), forged_stop),
                (keys.rollout(run, me), b"garbage on its own key: the path works"),
            ],
        )
        # The watcher is connected and hears the learner (its queryable), so silence means refusal;
        # its reply crosses the router's link to it behind anything the router let through.
        seen["weights_reply"] = query_weights(watcher, run) is not None
        s.close()
        for sub in subs:
            sub.undeclare()
        watcher.close()
        return seen
    raise SystemExit(f"unknown command {cmd}")


if __name__ == "__main__":
    print(json.dumps(main(sys.argv[1:])))
