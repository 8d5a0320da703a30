"""The actor's zenoh session. Bytes in, bytes out: no numerics here, no decoding either."""

from __future__ import annotations

import json
import os
import time
from collections.abc import Sequence

import zenoh

from .protocol import DEFAULT_MAX_PAYLOAD

DEFAULT_CONNECT = "tcp/127.0.0.1:7447"
# zenoh's rx limit: the largest valid payload plus headroom for zenoh's own framing (the learner's
# MAX_MESSAGE_SIZE, learner/src/net/transport.rs).
MAX_MESSAGE_SIZE = DEFAULT_MAX_PAYLOAD + (64 << 10)
# zenoh runs its work on tokio runtimes of its own (rx on 2 threads; tx, acc, net and app on one
# each), read from ZENOH_RUNTIME when the process first opens a session. Handing all of them over
# to one app thread saves thread wake-ups on each message: a request-reply server's round trip is
# shorter (bench/results/zenoh-runtime-ab.json), at the price of one thread for all its I/O.
SINGLE_RUNTIME = (
    "(rx: (handover: app), tx: (handover: app), acc: (handover: app), net: (handover: app), app: (worker_threads: 1))"
)


def use_zenoh_runtime(choice: str) -> str:
    """Sets ZENOH_RUNTIME for this process's zenoh, before its first session: ``single``
    (:data:`SINGLE_RUNTIME`) or ``default`` (zenoh's own); one already in the environment stays.
    Returns what is in effect, for the log."""
    if choice not in ("single", "default"):
        raise ValueError(f"zenoh runtime {choice!r}: use single or default")
    if "ZENOH_RUNTIME" in os.environ:
        return f"ZENOH_RUNTIME={os.environ['ZENOH_RUNTIME']!r} from the environment"
    if choice == "single":
        os.environ["ZENOH_RUNTIME"] = SINGLE_RUNTIME
        return "zenoh on one runtime thread"
    return "zenoh's default runtimes"


# The TLS settings that hold a file path, as the learner's net/tls_files.rs.
TLS_FILE_KEYS = (
    "root_ca_certificate",
    "listen_certificate",
    "listen_private_key",
    "connect_certificate",
    "connect_private_key",
)


class ConfigFileError(ValueError):
    """A file the zenoh config names is missing or unreadable: retrying cannot help."""


def check_tls_files(conf: zenoh.Config) -> None:
    """Fails naming the file when a certificate or key the config names cannot be read: zenoh's
    own error does not say which one."""
    for key in TLS_FILE_KEYS:
        setting = f"transport/link/tls/{key}"
        try:
            path = json.loads(conf.get_json(setting))
        except (zenoh.ZError, ValueError):
            continue
        if path is None:
            continue
        try:
            open(path, "rb").close()
        except OSError as e:
            raise ConfigFileError(f"zenoh config {setting}: cannot read {path}: {e.strerror}") from None


# The process that started zenoh's runtime here. A child forked after that inherits the runtime
# without its threads, and a session opened there hangs: refuse with an error instead.
_runtime_pid: int | None = None


def open_session(
    connect: Sequence[str] = (DEFAULT_CONNECT,),
    mode: str = "client",
    config_file: str | None = None,
    listen: Sequence[str] = (),
    lowlatency: bool = False,
) -> zenoh.Session:
    """Opens a client session to the learner (or a zenohd router), or with ``mode="router"`` and
    ``listen`` one that others connect to. Multicast scouting is off: explicit endpoints only, so
    runs and tests on one host never find each other. ``lowlatency`` asks for zenoh's low-latency
    unicast transport (each message written on the sender's thread, no batching, no QoS lanes):
    each link negotiates it, and gets zenoh's usual transport when the other end does not ask."""
    global _runtime_pid
    if _runtime_pid is not None and _runtime_pid != os.getpid():
        raise RuntimeError(
            "zenoh cannot be used in a process forked after its parent opened a zenoh session; "
            "start it with the 'spawn' or 'forkserver' multiprocessing context instead (e.g. "
            "gymnasium.vector.AsyncVectorEnv(..., context='spawn'))"
        )
    _runtime_pid = os.getpid()
    zenoh.init_log_from_env_or("error")
    conf = zenoh.Config.from_file(config_file) if config_file else zenoh.Config()
    conf.insert_json5("mode", json.dumps(mode))
    conf.insert_json5("scouting/multicast/enabled", "false")
    # As the learner's: a peer cannot make this process hold a message larger than any valid one.
    conf.insert_json5("transport/link/rx/max_message_size", str(MAX_MESSAGE_SIZE))
    if connect:
        conf.insert_json5("connect/endpoints", json.dumps(list(connect)))
    if listen:
        conf.insert_json5("listen/endpoints", json.dumps(list(listen)))
    if lowlatency:
        conf.insert_json5("transport/unicast/lowlatency", "true")
        conf.insert_json5("transport/unicast/qos/enabled", "false")  # zenoh refuses lowlatency with QoS lanes
    check_tls_files(conf)
    try:
        return zenoh.open(conf)
    except zenoh.ZError as e:
        where = f"listen on {list(listen)}" if listen else f"reach a learner or router at {list(connect)}"
        raise ConnectionError(f"cannot {where}: {e}") from None


def open_session_retry(connect: Sequence[str], timeout_s: float, **kw) -> zenoh.Session:
    """:func:`open_session`, retried until ``timeout_s``: the learner may still be starting."""
    end = time.monotonic() + timeout_s
    while True:
        try:
            return open_session(connect, **kw)
        except ConnectionError:
            if time.monotonic() >= end:
                raise
            time.sleep(0.25)


def reliable_publisher(session: zenoh.Session, key: str):
    """Blocks instead of dropping under congestion: rollouts must arrive."""
    return session.declare_publisher(key, congestion_control=zenoh.CongestionControl.BLOCK)


def get_one(session: zenoh.Session, key: str, timeout_s: float) -> bytes | None:
    """The first successful reply of a query, or None if nothing answered in time."""
    for reply in session.get(key, timeout=timeout_s):
        if reply.ok is not None:
            return reply.ok.payload.to_bytes()
    return None


def recv_timeout(subscriber, timeout_s: float):
    """The next sample of a FIFO subscriber, or None after ``timeout_s`` (polls ``try_recv``:
    the Python handler's ``recv`` has no timeout)."""
    end = time.monotonic() + timeout_s
    while True:
        sample = subscriber.try_recv()
        if sample is not None or time.monotonic() >= end:
            return sample
        time.sleep(0.002)
