"""``valex serve-env``: an :class:`EnvServer` behind zenoh queryables on
``valex/<run>/env/<name>/client/<client>/{spec,reset,step,close}`` and, for the fast path, a
subscriber on each session's ``…/client/<client>/act/<session>`` that publishes the answer on
``…/client/<client>/obs/<session>``; a session answers only its own client's keys; a liveliness token
on ``…/alive`` lets clients see the server go. The transport side only: bytes to
:meth:`EnvServer.handle` and its bytes back, one request at a time."""

from __future__ import annotations

import argparse
import json
import logging
import os
import re
import signal
import sys
import threading
import time
from typing import Any

import zenoh

from ..protocol import keys
from ..transport import open_session, use_zenoh_runtime
from .server import EnvServer

DEFAULT_LISTEN = "tcp/127.0.0.1:7450"
DEFAULT_RUN = "envs"
EXIT_HUNG = 3  # serve-env's exit code when an env in its own process outran --step-timeout
FAST_SID = re.compile(r"[0-9a-f]{16}")  # the last chunk of a session's act key
log = logging.getLogger("valex.serve-env")


def add_parser(sub) -> None:
    sp = sub.add_parser(
        "serve-env",
        help="serve a Gymnasium environment over zenoh (clients: valex.RemoteEnv, valex-learner eval --remote-env)",
        description="Serves a Gymnasium environment over zenoh queryables on "
        "valex/<run>/env/<name>/client/<client>/{spec,reset,step,close}: each client opens sessions "
        "with their own env instances on its own keys, then resets and steps them.",
    )
    sp.add_argument(
        "--env", required=True, metavar="ID", help="Gymnasium id, e.g. Hopper-v5 or valex/RoundaboutOneCar-v0"
    )
    sp.add_argument(
        "--name", required=True, metavar="NAME", help="name clients ask for (key valex/<run>/env/<NAME>/...)"
    )
    sp.add_argument(
        "--num-envs",
        type=int,
        default=1,
        metavar="K",
        help="envs per session, stepped as one batch: the default and the most a client may ask for (default 1)",
    )
    sp.add_argument("--run", default=DEFAULT_RUN, help=f"key namespace valex/<run>/... (default {DEFAULT_RUN!r})")
    sp.add_argument(
        "--listen",
        action="append",
        metavar="ENDPOINT",
        help=f"serve directly on this endpoint (router mode; default {DEFAULT_LISTEN} unless --connect)",
    )
    sp.add_argument(
        "--connect",
        action="append",
        metavar="ENDPOINT",
        help="join a learner or zenohd router as a client instead, e.g. tcp/10.0.0.5:7447",
    )
    sp.add_argument("--zenoh-config", metavar="FILE", help="zenoh JSON5 config file (TLS, access control, ...)")
    sp.add_argument("--max-sessions", type=int, default=8, help="sessions open at once; more are refused (default 8)")
    sp.add_argument(
        "--max-sessions-per-client",
        type=int,
        help="sessions one client (its key subtree; under the ACL, its certificate) may hold (default: --max-sessions)",
    )
    sp.add_argument(
        "--session-timeout",
        type=float,
        default=300.0,
        metavar="SECONDS",
        help="close a session idle this long: its client is gone (default 300)",
    )
    sp.add_argument(
        "--step-timeout",
        type=float,
        default=60.0,
        metavar="SECONDS",
        help="a step or reset of a session's envs may take this long; a hung env blocks every session and "
        "zenoh's keep-alive. With --workers its worker is stopped and only its session fails; in the server's "
        f"own process it cannot be stopped, so the server exits (code {EXIT_HUNG}) naming it, and its clients "
        "see it gone (default 60; 0: no limit)",
    )
    sp.add_argument(
        "--max-request-bytes", type=int, default=16 << 20, help="larger requests are refused (default 16 MiB)"
    )
    sp.add_argument(
        "--workers",
        type=int,
        default=0,
        metavar="W",
        help="step each session's envs in W worker processes, a share each, in parallel (default 0: in the "
        "server's process); worth it only when an env step costs well more than a round trip between processes "
        "(0.2-0.5 ms on a 2-core VM) and the host has cores to spare. Opening a session then takes a second or so",
    )
    sp.add_argument(
        "--threads",
        type=int,
        default=1,
        metavar="T",
        help="step each session's envs on T threads of the server's process, a share each (default 1: the "
        "serving thread). Pays for envs whose step releases the GIL, as MuJoCo's does (16 Hopper envs: 0.80x the "
        "time of 16 local steps on 2 threads, 1.17x on one, on a 2-core VM); envs written in Python gain nothing. "
        "Not with --workers",
    )
    sp.add_argument(
        "--zenoh-runtime",
        choices=("single", "default"),
        default="single",
        help="zenoh's own threads: 'single' hands all its runtimes to one thread, fewer wake-ups a step (0.92x the "
        "MountainCar round trip on a 2-core VM); 'default' is zenoh's (rx on 2 threads, tx, acc, net, app). "
        "A ZENOH_RUNTIME in the environment is used as it is (default: single)",
    )
    sp.add_argument(
        "--lowlatency",
        action=argparse.BooleanOptionalAction,
        default=True,
        help="offer zenoh's low-latency transport on this server's links (each message written at once, no "
        "batching, no QoS lanes); a client or router that does not ask for it gets zenoh's usual one "
        "(default: on; valex's env clients ask for it)",
    )
    sp.add_argument("--env-kwargs", default="{}", metavar="JSON", help="keyword arguments for gymnasium.make, as JSON")
    sp.set_defaults(func=run)


def serve(session: zenoh.Session, server: EnvServer, run: str, stop: threading.Event, where: str = "") -> None:
    """Answers queries and the sessions' fast-path publications until ``stop`` is set; idle
    sessions are reaped about 4× per timeout."""
    lock = threading.Lock()
    prefix = keys.env_clients(run, server.name) + "/"  # then <client>/<op> or <client>/act/<session>
    routes: dict = {}  # an open session's act key -> (its id, its owner, the publisher of its replies)

    def prune() -> None:
        """Undeclares the publishers of sessions closed or reaped since (under ``lock``)."""
        for key, (sid, _, publisher) in list(routes.items()):
            if sid not in server.sessions:
                publisher.undeclare()
                del routes[key]

    def on_query(query) -> None:
        start = time.perf_counter()
        # The client is the key's: under the ACL only its certificate may query its subtree.
        owner, _, op = str(query.key_expr)[len(prefix) :].partition("/")
        payload = query.payload.to_bytes() if query.payload is not None else b""
        with lock:
            ok, reply = server.handle(op, payload, owner=owner)
            sending = time.perf_counter()
            # Errors go back as error replies, so a generic zenoh client also sees them as such.
            if ok:
                query.reply(query.key_expr, reply)
            else:
                query.reply_err(reply)
            query.drop()  # sends the final message now, not when the object is collected
            end = time.perf_counter()
            server.record(op, end - start, end - sending)
            if routes:
                prune()

    def on_act(sample) -> None:
        start = time.perf_counter()
        key = str(sample.key_expr)
        with lock:
            route = routes.get(key)
            if route is None:
                owner, _, rest = key[len(prefix) :].partition("/")
                way, _, chunk = rest.partition("/")
                if way != "act" or not FAST_SID.fullmatch(chunk):
                    log.warning("ignored a publication on %s: not a session's act key", key)
                    return
                sid = int(chunk, 16)
                # The reply goes to the publisher's own subtree: never to another client's keys.
                reply_key = keys.env_session(run, server.name, owner, "obs", sid)
                s = server.sessions.get(sid)
                if s is not None and s.owner == owner:  # declared once: no key to parse and route per reply
                    route = routes[key] = (sid, owner, fast_publisher(session, reply_key))
                else:
                    # A session this server does not know (closed, reaped, opened on the server
                    # before a restart, or another client's): its client learns why instead of
                    # timing out.
                    _, reply = server.handle("act", sample.payload.to_bytes(), key_session=sid, owner=owner)
                    sending = time.perf_counter()
                    fast_put(session, reply_key, reply)
                    end = time.perf_counter()
                    server.record("act", end - start, end - sending)
                    return
            sid, owner, publisher = route
            _, reply = server.handle("act", sample.payload.to_bytes(), key_session=sid, owner=owner)
            sending = time.perf_counter()
            publisher.put(reply)
            end = time.perf_counter()
            server.record("act", end - start, end - sending)

    served = threading.Event()  # set on the way out, however serving ends: the watchdog goes too
    hung = watch_steps(server, served)
    # Direct callbacks, on zenoh's own thread: not handed to a Python thread first (one wake-up less).
    queryable = session.declare_queryable(prefix + "*/*", zenoh.handlers.Callback(on_query, indirect=False))
    subscriber = session.declare_subscriber(prefix + "*/act/*", zenoh.handlers.Callback(on_act, indirect=False))
    token = session.liveliness().declare_token(keys.env_alive(run, server.name))
    log.info(
        "serving %s as %r (%d env(s) per session, at most %d sessions) on %s<client>/{spec,reset,step,close,act/*}%s",
        server.env_id,
        server.name,
        server.num_envs,
        server.max_sessions,
        prefix,
        where,
    )
    try:
        while not stop.wait(min(1.0, server.session_timeout / 4)):
            with lock:
                server.reap()
                prune()
    finally:
        served.set()
        if hung is not None:
            hung.join()
        token.undeclare()
        subscriber.undeclare()
        queryable.undeclare()
        with lock:
            server.close()
            prune()
            handling = server.handling_us()
        if handling:
            log.info(
                "served %d requests; handling time p50 %.1f us, p99 %.1f us; steps beyond the envs' own calls "
                "p50 %.1f us, p99 %.1f us, of which sending the reply p50 %.1f us, p99 %.1f us",
                server.requests,
                *handling,
            )


def watch_steps(server: EnvServer, stop: threading.Event) -> threading.Thread | None:
    """Ends the process when a request to envs in the server's own process outruns
    ``server.step_timeout``: the env holds zenoh's thread, so no session is answered and no
    keep-alive sent until it returns, and a thread cannot be stopped from outside. Exiting lets the
    clients see the server gone at once instead of each waiting out its own timeout. Reads
    ``server.busy`` without the lock the hung request holds. None when there is nothing to watch
    (no limit, or worker processes, which :class:`WorkerBatch` stops itself)."""
    if server.step_timeout is None or server.workers:
        return None
    limit = server.step_timeout

    def watch() -> None:
        while not stop.wait(min(1.0, limit / 4)):
            busy = server.busy
            if busy is not None and time.monotonic() - busy[0] > limit:
                log.error(
                    "the %s of client %r has been in the envs for more than %g s (--step-timeout): the env "
                    "is hung and holds every session and zenoh's keep-alive; exiting (serve with --workers "
                    "to lose only the hung session)",
                    busy[1],
                    busy[2],
                    limit,
                )
                os._exit(EXIT_HUNG)

    thread = threading.Thread(target=watch, name="valex-serve-env-watchdog", daemon=True)
    thread.start()
    return thread


# The fast path's publications go at once, not batched (express), and are never dropped (Block):
# a lost step would stall its client until the timeout.
FAST: dict[str, Any] = dict(congestion_control=zenoh.CongestionControl.BLOCK, express=True)


def fast_publisher(session: zenoh.Session, key: str) -> zenoh.Publisher:
    return session.declare_publisher(key, **FAST)


def fast_put(session: zenoh.Session, key: str, payload: bytes) -> None:
    session.put(key, payload, **FAST)


_LOOPBACK = re.compile(r"^(127\.\d+\.\d+\.\d+|localhost|\[::1\])(:\d+)?$")


def unprotected(endpoints) -> list:
    """The endpoints among ``endpoints`` that take plain connections from beyond this host: not
    ``tls/`` (or ``quic/``, TLS too), and not on a loopback address."""
    out = []
    for e in endpoints:
        scheme, _, rest = e.partition("/")
        if scheme not in ("tls", "quic") and not _LOOPBACK.match(rest.split("#", 1)[0]):
            out.append(e)
    return out


def run(args) -> int:
    logging.basicConfig(level=logging.INFO, format="%(asctime)s serve-env: %(message)s", stream=sys.stderr)
    keys.check_name("run", args.run)
    keys.check_name("name", args.name)
    try:
        env_kwargs = json.loads(args.env_kwargs)
    except json.JSONDecodeError as e:
        raise ValueError(f"--env-kwargs is not JSON: {e}") from None
    server = EnvServer(
        args.env,
        args.name,
        args.num_envs,
        args.max_sessions,
        args.session_timeout,
        args.max_request_bytes,
        env_kwargs,
        args.workers,
        args.threads,
        args.max_sessions_per_client,
        args.step_timeout or None,
    )
    runtime = use_zenoh_runtime(args.zenoh_runtime)
    if args.connect:
        session = open_session(args.connect, mode="client", config_file=args.zenoh_config, lowlatency=args.lowlatency)
        where = f"connected to {args.connect}"
    else:
        listen = args.listen or [DEFAULT_LISTEN]
        for endpoint in unprotected(listen):
            log.warning(
                "listening on %s without TLS: whoever reaches it can open sessions, step the envs and read "
                "what they return; use a tls/ endpoint with a --zenoh-config from deploy/zenoh/make-config.py, "
                "or a loopback address (docs/usage.md, Serving environments)",
                endpoint,
            )
        session = open_session(
            (), mode="router", config_file=args.zenoh_config, listen=listen, lowlatency=args.lowlatency
        )
        where = f"listening on {listen}"
    where += f", {runtime}" + (", low-latency transport offered" if args.lowlatency else "")
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    try:
        serve(session, server, args.run, stop, f", {where}")
    finally:
        session.close()
    log.info("stopped")
    return 0
