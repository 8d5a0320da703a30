"""Clients of ``valex serve-env``: :class:`EnvClient` (one session of K envs, batched numpy
arrays) and :class:`RemoteEnv`, a ``gymnasium.Env`` on a one-env session, registered as
``valex/Remote-v0``. The remote spaces are mirrored exactly (bounds and dtype); observations come
back bit for bit as the server's env produced them."""

from __future__ import annotations

import contextlib
import json
import os
import re
import socket
import threading
import time
import weakref
from collections.abc import Sequence
from typing import Any

import gymnasium as gym
import numpy as np
import zenoh

from .. import protocol as p
from ..protocol import keys
from ..transport import open_session
from . import spaces
from .serve import DEFAULT_LISTEN, DEFAULT_RUN, fast_publisher

DEFAULT_TIMEOUT_S = 10.0


class RemoteEnvError(RuntimeError):
    """The server refused a request; ``code`` is its :class:`valex.protocol.EnvErrorCode`."""

    def __init__(self, code: p.EnvErrorCode, message: str):
        super().__init__(f"{code.name.lower()}: {message}")
        self.code = code


class ServerGone(ConnectionError):
    """The env server's liveliness token went: it stopped, died or restarted, and the session's
    envs went with it."""


_WAKE = b""  # the watchdog's word to a blocked receive; no reply is empty
_NO_RESET = np.zeros(0, np.uint8)  # an act's reset mask when no env is reset
_NO_RESET.flags.writeable = False


class _SharedSessions:
    """One zenoh session per (endpoints, config) and process, shared by its clients (a vector of
    16 RemoteEnvs need not open 16 sessions); closed with its last client."""

    def __init__(self):
        self._lock = threading.Lock()
        self._open: dict = {}

    def acquire(self, connect: tuple, config_file: str | None) -> zenoh.Session:
        key = (os.getpid(), connect, config_file)  # a forked child must not reuse its parent's
        with self._lock:
            session, users = self._open.get(key, (None, 0))
            if session is None:
                # Low latency where the server offers it (serve-env does unless --no-lowlatency).
                session = open_session(connect, mode="client", config_file=config_file, lowlatency=True)
            self._open[key] = (session, users + 1)
            return session

    def release(self, connect: tuple, config_file: str | None) -> None:
        key = (os.getpid(), connect, config_file)
        with self._lock:
            session, users = self._open.pop(key, (None, 0))
            if users > 1:
                self._open[key] = (session, users - 1)
            elif session is not None:
                session.close()


_SESSIONS = _SharedSessions()


def default_client() -> str:
    """``<host>-<pid>``, made a key chunk: the name of this client's key subtree when none is given.
    Under the ACL it must be the client's certificate CN instead (``client=``)."""
    return re.sub(r"[^A-Za-z0-9_.-]", "-", f"{socket.gethostname()}-{os.getpid()}")[:128]


class _Link:
    """What zenoh's liveliness callback and the fast path's watchdog thread share with an
    :class:`EnvClient`, kept apart from it: holding no reference to the client, they let a client
    dropped without ``close()`` be collected, and its finaliser close the session."""

    def __init__(self, timeout: float):
        self.alarm = threading.Event()  # wakes the watchdog: the server went, a new timeout, or close
        self.seen = threading.Event()  # the server's liveliness token is here
        self.timeout = timeout
        self.open = False  # a session is open
        self.gone = False  # its server went
        # The pending fast-path request's deadline (None: none pending), read by the watchdog.
        self.deadline: float | None = None
        self.wake: zenoh.Publisher | None = None

    def on_alive(self, sample) -> None:
        if sample.kind == zenoh.SampleKind.PUT:
            self.seen.set()
        elif self.open:  # the server of this session went
            self.gone = True
            self.alarm.set()
        else:
            self.seen.clear()

    def watch(self) -> None:
        """Wakes a fast-path receive that has waited past its deadline, or whose server went.
        Idle, it sleeps a whole timeout: a request only writes its deadline, never signals."""
        fired = None  # the deadline already woken for
        while self.open:
            d = self.deadline
            if d is not None and d != fired and (self.gone or time.monotonic() >= d) and self.wake is not None:
                fired = d
                self.wake.put(_WAKE)
            self.alarm.wait(self.timeout if d is None or d == fired else max(0.0, d - time.monotonic()))
            self.alarm.clear()


def _finish(link: _Link, zenoh_session, close_key: str, sid: int, declared: list, watchdog, where: tuple, wait: float):
    """Closes a session (its envs on the server) and releases what its client held: ``close()``,
    or the finaliser of a client collected without it (then waiting at most ``wait`` seconds for
    the server, as at interpreter exit). A server that is already gone is fine."""
    link.open = False
    try:
        if not link.gone:
            zenoh_session.get(close_key, payload=p.encode(p.EnvClose(sid)), timeout=wait).recv()
    except Exception:  # no reply in time, or zenoh already closing: the server's idle timeout reaps it
        pass
    finally:
        link.alarm.set()
        if watchdog is not None and watchdog is not threading.current_thread():
            watchdog.join()
        for d in reversed(declared):
            with contextlib.suppress(zenoh.ZError):  # the zenoh session already closed (at exit)
                d.undeclare()
        declared.clear()
        _SESSIONS.release(*where)


class EnvClient:
    """One session on a served env: ``reset`` and ``step`` take and return ``(K, …)`` arrays.

    Open, reset and close are queries; with ``fast`` (the default) steps take the fast path, a
    publication each way on the session's own keys (:meth:`act`), the reply taken by a blocking
    receive on the caller's thread. Every call waits at most
    ``timeout`` seconds for the reply and then raises ``TimeoutError`` naming the server; a server
    that goes away (its liveliness token vanishes) fails the waiting call and every later one at
    once with :class:`ServerGone`; a refused request raises :class:`RemoteEnvError`.

    ``client`` names this client's key subtree (default ``<host>-<pid>``); the server answers a
    session only on the subtree that opened it. Behind a router with the ACL of
    deploy/zenoh/make-config.py it must be the client certificate's CN."""

    def __init__(
        self,
        name: str,
        connect: Sequence[str] | str = (DEFAULT_LISTEN,),
        run: str = DEFAULT_RUN,
        num_envs: int = 0,
        timeout: float = DEFAULT_TIMEOUT_S,
        zenoh_config: str | None = None,
        client: str | None = None,
        fast: bool = True,
    ):
        keys.check_name("run", run)
        keys.check_name("name", name)
        self.client = keys.check_name("client", client or default_client())
        self._link = _Link(float(timeout))
        self.name, self.run = name, run
        self._connect, self._config = (connect,) if isinstance(connect, str) else tuple(connect), zenoh_config
        self._zenoh = _SESSIONS.acquire(self._connect, zenoh_config)
        self._session_id: int | None = None
        self._declared: list = []  # undeclared on close
        try:
            self._declared.append(
                self._zenoh.liveliness().declare_subscriber(
                    keys.env_alive(run, name), self._link.on_alive, history=True
                )
            )
            # A server still starting (or restarting) is waited for, up to the timeout; its token
            # comes after its queryable, so the Open finds the queryable declared.
            if not self._link.seen.wait(self.timeout):
                raise self._no_reply(keys.env(run, name, self.client, "spec"), "running and reachable")
            spec = self._call("spec", p.EnvOpen(self.client, num_envs), p.EnvSpec)
        except BaseException:
            self._undeclare()
            _SESSIONS.release(self._connect, self._config)
            raise
        self.spec = spec
        self._session_id = spec.session
        self._link.open = True
        self._seq = 0
        self._act_pub = None
        self._obs_sub = None
        self._watchdog: threading.Thread | None = None
        if fast:  # declared before the first step: reset's round trip carries the declaration
            obs_key = keys.env_session(run, name, self.client, "obs", spec.session)
            # A FIFO received on the caller's thread, not a callback handing each reply to a
            # queue: that hand-over is a thread wake-up per step (MountainCar's round trip
            # 339 → 298 µs, bench/results/env-server-ab-fifo.json).
            self._obs_sub = self._zenoh.declare_subscriber(obs_key, zenoh.handlers.FifoChannel(64))
            self._declared.append(self._obs_sub)
            # The receive has no timeout: the watchdog ends a wait past its deadline, or on a
            # server gone, with an empty sample on the same key that never leaves this session.
            self._link.wake = self._zenoh.declare_publisher(obs_key, allowed_destination=zenoh.Locality.SESSION_LOCAL)
            self._declared.append(self._link.wake)
            self._act_pub = fast_publisher(self._zenoh, keys.env_session(run, name, self.client, "act", spec.session))
            self._declared.append(self._act_pub)
            self._watchdog = threading.Thread(target=self._link.watch, name=f"valex-env-{name}-watchdog", daemon=True)
            self._watchdog.start()
        self.num_envs = spec.num_envs
        self.observation_space = spaces.from_wire(spec.observation_space)
        self.action_space = spaces.from_wire(spec.action_space)
        self._act_size = p.space_flat_size(spec.action_space)
        self._obs_size = p.space_flat_size(spec.observation_space)
        self._obs_key = keys.env_session(run, name, self.client, "obs", spec.session)
        close_key = keys.env(run, name, self.client, "close")
        where = (self._connect, self._config)
        # What closing takes, none of it the client itself: the finaliser must not keep it alive.
        self._held = (self._link, self._zenoh, close_key, spec.session, self._declared, self._watchdog, where)
        self._finalizer = weakref.finalize(self, _finish, *self._held, 2.0)

    @property
    def timeout(self) -> float:
        """Seconds any call waits for its reply."""
        return self._link.timeout

    @timeout.setter
    def timeout(self, seconds: float) -> None:
        self._link.timeout = float(seconds)
        self._link.alarm.set()  # the watchdog's idle wait is one (old) timeout long

    def _no_reply(self, key: str, state: str) -> TimeoutError:
        return TimeoutError(
            f"no reply from env server {self.name!r} on {key} within {self.timeout:g} s "
            f"(is `valex serve-env --name {self.name}` {state} at {list(self._connect)}?)"
        )

    def _raise_gone(self):
        raise ServerGone(
            f"env server {self.name!r} went away (stopped, restarted or unreachable): "
            f"session {self._session_id or 0:#x} and its envs are gone; open a new one"
        )

    def _undeclare(self) -> None:
        for d in reversed(self._declared):
            d.undeclare()
        self._declared.clear()

    def _call(self, op: str, request, expect):
        if self._link.gone:
            self._raise_gone()
        key = keys.env(self.run, self.name, self.client, op)
        try:
            reply = self._zenoh.get(key, payload=p.encode(request), timeout=self.timeout).recv()
        except zenoh.ZError:  # the reply channel closed empty: no server answered in time
            if self._link.gone:
                self._raise_gone()
            raise self._no_reply(key, "running and reachable") from None
        return self._reply(reply.result.payload.to_bytes(), key, expect)

    def _reply(self, raw: bytes, key: str, expect):
        try:
            msg = p.decode_any(raw)
        except p.ProtocolError as e:
            raise RemoteEnvError(p.EnvErrorCode.BAD_REQUEST, f"undecodable reply from {key}: {e}") from None
        if isinstance(msg, p.EnvError):
            raise RemoteEnvError(msg.code, msg.message)
        if not isinstance(msg, expect):
            raise RemoteEnvError(
                p.EnvErrorCode.BAD_REQUEST, f"{key} answered {type(msg).__name__}, not {expect.__name__}"
            )
        return msg

    def _check(self, msg) -> None:
        if msg.num_envs != self.num_envs or msg.obs_size != self._obs_size:
            raise RemoteEnvError(
                p.EnvErrorCode.BAD_REQUEST,
                f"reply of {msg.num_envs} x {msg.obs_size} observations does not match the session's spec",
            )

    def decode_infos(self, msg) -> list:
        """The replies' info dicts; anything else from a server is its fault, named."""
        try:
            infos = [{} if i == "{}" else json.loads(i) for i in msg.infos]  # most envs' infos are empty
        except json.JSONDecodeError as e:
            raise RemoteEnvError(
                p.EnvErrorCode.BAD_REQUEST, f"env server {self.name!r} sent an info that is not JSON: {e}"
            ) from None
        if not all(isinstance(i, dict) for i in infos):
            raise RemoteEnvError(
                p.EnvErrorCode.BAD_REQUEST, f"env server {self.name!r} sent an info that is not a JSON object"
            )
        return infos

    def reset(self, seed: int | None = None, mask=None, options: dict | None = None):
        """``(obs (K, obs size) f64, infos)``; env i gets ``seed + i``; with ``mask`` only those envs reset."""
        mask = np.zeros(0, np.uint8) if mask is None else np.asarray(mask, np.uint8)
        msg = self._call(
            "reset", p.EnvReset(self._sid(), seed, mask, json.dumps(options) if options else ""), p.EnvResetReply
        )
        self._check(msg)
        return msg.obs, self.decode_infos(msg)

    def _flat_actions(self, actions) -> np.ndarray:
        a = np.asarray(actions, np.float64).reshape(-1)
        if a.size != self.num_envs * self._act_size:
            raise ValueError(
                f"expected {self.num_envs} x {self._act_size} action values for {self.action_space}, got {a.size}"
            )
        return a

    def step(self, actions):
        """``(obs, rewards, terminated, truncated, infos)`` for ``(K, action size)`` actions."""
        if self._act_pub is not None:
            msg = self.act(actions)
        else:
            msg = self._call("step", p.EnvStep(self._sid(), self._flat_actions(actions)), p.EnvStepReply)
            self._check(msg)
        return (msg.obs, msg.rewards, msg.terminated.astype(bool), msg.truncated.astype(bool), self.decode_infos(msg))

    def act(self, actions, reset=None, autoreset: bool = False) -> p.EnvActed:
        """One fast-path step (:class:`valex.protocol.EnvActed`): envs where ``reset`` is true are
        reset instead of stepped (gymnasium's next-step autoreset); with ``autoreset``, envs that
        end now are reset at once, their final observations in ``final_obs`` (SB3's same-step)."""
        if self._act_pub is None or self._obs_sub is None:
            raise RuntimeError("this EnvClient was opened with fast=False: act needs the fast path")
        sid = self._sid()  # a closed client's subscriber is gone too
        a = self._flat_actions(actions)
        mask = _NO_RESET if reset is None else np.asarray(reset, np.uint8).reshape(-1)
        if mask.size not in (0, self.num_envs):
            raise ValueError(f"reset has {mask.size} entries, the session {self.num_envs} envs")
        sub = self._obs_sub
        while sub.try_recv() is not None:  # anything here answered an earlier request that timed out
            pass
        key = self._obs_key
        deadline = time.monotonic() + self.timeout
        self._link.deadline = deadline  # before the check: a server gone after it still wakes the receive
        try:
            if self._link.gone:
                self._raise_gone()
            self._seq += 1
            self._act_pub.put(p.encode(p.EnvAct(sid, self._seq, mask, autoreset, a)))
            while True:
                raw = sub.recv().payload.to_bytes()
                if raw == _WAKE:
                    if self._link.gone:
                        self._raise_gone()
                    if time.monotonic() >= deadline:
                        raise self._no_reply(key, "still running and reachable")
                    continue  # an earlier request's wake-up
                msg = self._reply(raw, key, p.EnvActed)
                if msg.seq == self._seq:
                    break
        finally:
            self._link.deadline = None
        self._check(msg)
        if autoreset:
            ended = int(np.count_nonzero(msg.terminated | msg.truncated))
            if msg.final_obs.shape[0] != ended:
                raise RemoteEnvError(
                    p.EnvErrorCode.BAD_REQUEST,
                    f"{key}: {msg.final_obs.shape[0]} final observations for {ended} ended envs",
                )
        return msg

    def _sid(self) -> int:
        if self._session_id is None:
            raise RuntimeError(f"the session on env server {self.name!r} is closed")
        return self._session_id

    def close(self) -> None:
        """Closes the session (its envs on the server); a server that is already gone is fine.
        A client collected without it closes its session too, waiting at most 2 s for the server."""
        if self._session_id is None:
            return
        self._session_id = None
        if self._finalizer.detach() is not None:
            _finish(*self._held, self.timeout)


class RemoteEnv(gym.Env):
    """A Gymnasium env stepped by ``valex serve-env`` on another process or machine:
    ``gymnasium.make("valex/Remote-v0", name="hopper", connect="tcp/10.0.0.5:7450")``."""

    metadata = {"render_modes": []}

    def __init__(
        self,
        name: str,
        connect: Any = DEFAULT_LISTEN,
        run: str = DEFAULT_RUN,
        timeout: float = DEFAULT_TIMEOUT_S,
        zenoh_config: str | None = None,
        client: str | None = None,
    ):
        self._client = EnvClient(
            name, connect, run, num_envs=1, timeout=timeout, zenoh_config=zenoh_config, client=client
        )
        self.observation_space = self._client.observation_space
        self.action_space = self._client.action_space
        self.remote_env_id = self._client.spec.env_id
        # A Dict / Tuple observation arrives flattened: where each leaf is (valex.envs.obs_slices).
        self.obs_layout = self._client.spec.obs_layout

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        obs, infos = self._client.reset(seed, options=options)
        return spaces.value_of(self.observation_space, obs[0]), infos[0]

    def step(self, action):
        row = spaces.flat_value(action)
        obs, r, term, trunc, infos = self._client.step(row[None])
        return spaces.value_of(self.observation_space, obs[0]), float(r[0]), bool(term[0]), bool(trunc[0]), infos[0]

    def close(self):
        self._client.close()
        super().close()
