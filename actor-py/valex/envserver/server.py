"""The environment server's sessions and request handling (docs/design.md §4 "Environment server").

:class:`EnvServer` turns request bytes into reply bytes and never touches the network: the zenoh
side (:mod:`valex.envserver.serve`) calls :meth:`EnvServer.handle` for every query and fast-path
publication, under one lock, so requests are handled one at a time. Each session owns its
K env instances (an :class:`~valex.envserver.batch.EnvBatch`; with ``threads`` a
:class:`~valex.envserver.threads.ThreadBatch` stepping shares of them on threads, with ``workers``
a :class:`~valex.envserver.workers.WorkerBatch` in worker processes); a
session idle for ``session_timeout`` seconds is closed, so a client that vanished does not keep
its envs forever. A step or reset that outruns ``step_timeout`` stops its worker process and fails
its session (workers), or, in the server's own process where it cannot be stopped, ends the server
(``busy`` is what :func:`valex.envserver.serve.watch_steps` reads).
"""

from __future__ import annotations

import json
import logging
import os
import secrets
import socket
import time
from collections import deque
from dataclasses import dataclass, field

import gymnasium as gym
import numpy as np

from .. import protocol as p
from ..envs import flatten_structured, gym_make, layout_of
from ..protocol.fastpath import act_fields, encode_acted
from . import spaces
from .batch import EnvBatch, EnvFailure
from .threads import ThreadBatch
from .workers import WorkerBatch

log = logging.getLogger("valex.serve-env")
WARN_EVERY_S = 60.0  # a refused request is logged once a minute per error code, then counted

# The query keys and what each takes; "act" is the fast path's (a publication on the session's key).
OPS: dict[str, type[p.EnvRequest]] = {
    "spec": p.EnvOpen,
    "reset": p.EnvReset,
    "step": p.EnvStep,
    "close": p.EnvClose,
    "act": p.EnvAct,
}


# The requests that call the envs' step or reset, which --step-timeout bounds.
STEPPING = frozenset(("act", "step", "reset"))


class RequestError(Exception):
    """A refused request: becomes an ``EnvError`` reply."""

    def __init__(self, code: p.EnvErrorCode, message: str):
        super().__init__(message)
        self.code = code


@dataclass
class Session:
    id: int
    # The client whose keys opened it (``…/client/<owner>/…``): only requests on those keys reach
    # it. Under the ACL a certificate has only its own keys, so no other client can step it.
    owner: str
    client: str  # what the client called itself in EnvOpen, for the log
    batch: EnvBatch
    last_used: float = field(default_factory=time.monotonic)


class EnvServer:
    def __init__(
        self,
        env_id: str,
        name: str,
        num_envs: int = 1,
        max_sessions: int = 8,
        session_timeout: float = 300.0,
        max_request_bytes: int = 16 << 20,
        env_kwargs: dict | None = None,
        workers: int = 0,
        threads: int = 1,
        max_sessions_per_client: int | None = None,
        step_timeout: float | None = None,
    ):
        if num_envs < 1 or max_sessions < 1 or session_timeout <= 0 or max_request_bytes < p.HEADER_LEN:
            raise ValueError(
                f"--num-envs {num_envs} / --max-sessions {max_sessions}: both must be at least 1; "
                f"--session-timeout {session_timeout} / --max-request-bytes {max_request_bytes}: "
                f"positive, the latter at least {p.HEADER_LEN}"
            )
        if workers < 0:
            raise ValueError(f"--workers {workers}: 0 (step in the server's process) or more worker processes")
        if threads < 1 or (threads > 1 and workers):
            raise ValueError(
                f"--threads {threads}: 1 (the serving thread) or more threads of the server's process, "
                f"and not with --workers ({workers})"
            )
        if step_timeout is not None and not step_timeout > 0:
            raise ValueError(f"--step-timeout {step_timeout}: a positive number of seconds (or 0: no limit)")
        self.env_id, self.name, self.num_envs, self.workers, self.threads = env_id, name, num_envs, workers, threads
        self.step_timeout = step_timeout
        # (since, op, client) of the step or reset being handled, read without the lock by serve()'s
        # watchdog; formatted only if it fires, as this is set on every step.
        self.busy: tuple[float, str, str] | None = None
        self.max_sessions, self.session_timeout, self.max_request_bytes = (
            max_sessions,
            session_timeout,
            max_request_bytes,
        )
        # One client (one certificate under the ACL) cannot take every session: default, all of them.
        self.max_sessions_per_client = max_sessions if max_sessions_per_client is None else max_sessions_per_client
        if self.max_sessions_per_client < 1:
            raise ValueError(f"--max-sessions-per-client {max_sessions_per_client}: at least 1")
        self.env_kwargs = dict(env_kwargs or {})
        self.sessions: dict[int, Session] = {}
        self.refused: dict[p.EnvErrorCode, int] = {}  # per code, since the server started
        self.requests = 0
        self._handle_s: deque = deque(maxlen=100_000)  # the latest requests' handling times
        self._overhead_s: deque = deque(maxlen=100_000)  # the latest steps' handling beyond the envs
        self._send_s: deque = deque(maxlen=100_000)  # of which handing their replies to the transport
        self.last_step_s = 0.0
        self._warned: dict[p.EnvErrorCode, tuple[float, int]] = {}  # code -> (last logged, count then)
        self.server = f"{name} on {socket.gethostname()} (pid {os.getpid()})"
        probe = self._make()  # fail before serving: bad id, kwargs or spaces
        try:
            self.observation_space, self.action_space = probe.observation_space, probe.action_space
            self.wire_obs = spaces.to_wire(self.observation_space, f"{env_id}: observation space")
            self.wire_act = spaces.to_wire(self.action_space, f"{env_id}: action space")
            self.max_episode_steps = probe.spec.max_episode_steps if probe.spec is not None else None
            self.obs_layout = layout_of(probe)
        finally:
            probe.close()
        self.obs_size = p.space_flat_size(self.wire_obs)
        self.act_size = p.space_flat_size(self.wire_act)

    def _make(self) -> gym.Env:
        return flatten_structured(gym_make(self.env_id, **self.env_kwargs))

    # ------------------------------------------------------------------ requests

    def handle(self, op: str, payload, key_session: int | None = None, owner: str = "") -> tuple[bool, bytes]:
        """``(ok, reply bytes)`` for one request sent to ``…/env/<name>/client/<owner>/<op>`` (or,
        for "act", to the session ``key_session``'s act key); never raises for anything a client
        sends. A session answers only requests on its owner's keys. ``last_step_s`` is then the time
        spent in the envs' own calls."""
        self.requests += 1
        self.last_step_s = 0.0
        if op in STEPPING:
            self.busy = (time.monotonic(), op, owner)
        try:
            if op == "act":
                reply = self._usual_act(payload, key_session, owner)
                if reply is not None:
                    return True, reply
            return True, p.encode(self._dispatch(op, payload, key_session, owner))
        except RequestError as e:
            self._refused(op, e)
            return False, p.encode(p.EnvError(e.code, str(e)))
        finally:
            self.busy = None

    def _usual_act(self, payload, sid: int | None, owner: str) -> bytes | None:
        """Each step's case — a valid EnvAct on its own session's key, within the size limit,
        with the session's number of actions and no env reset — stepped without the message
        objects and the checks it passes; None for anything else, which ``_dispatch`` then
        answers or refuses (its errors, stepping, are ``_dispatch``'s too)."""
        fields = act_fields(payload)
        if fields is None or len(payload) > self.max_request_bytes:
            return None
        session, seq, n_reset, autoreset, actions = fields
        s = self.sessions.get(session)
        if n_reset or session != sid or s is None or s.owner != owner or actions.size != s.batch.k * self.act_size:
            return None
        s.last_used = time.monotonic()
        b = s.batch
        try:
            infos, final = b.step(actions, None, autoreset)
        except EnvFailure as e:
            raise RequestError(e.code, str(e)) from None
        finally:
            self.last_step_s, b.step_s = b.step_s, 0.0
        return encode_acted(seq, b.k, self.obs_size, b.obs, b.rewards, b.terminated, b.truncated, infos, final)

    def record(self, op: str, handling_s: float, sending_s: float = 0.0) -> None:
        """Books one served request: its handling time as the transport measured it (payload in
        to reply sent) and, for steps, that time beyond the envs' own calls and the part of it
        spent handing the reply to the transport (``sending_s``)."""
        self._handle_s.append(handling_s)
        if op in ("step", "act"):
            self._overhead_s.append(handling_s - self.last_step_s)
            self._send_s.append(sending_s)

    def handling_us(self) -> tuple[float, ...] | None:
        """p50 and p99 of the latest requests' handling time, of the steps' time beyond the envs'
        own calls, and of the steps' sending time, in µs (NaN without steps)."""
        if not self._handle_s:
            return None
        q = np.percentile(np.asarray(self._handle_s) * 1e6, [50, 99])
        o = np.percentile(np.asarray(self._overhead_s) * 1e6, [50, 99]) if self._overhead_s else (np.nan,) * 2
        t = np.percentile(np.asarray(self._send_s) * 1e6, [50, 99]) if self._send_s else (np.nan,) * 2
        return tuple(float(x) for x in (*q, *o, *t))

    def _refused(self, op: str, e: RequestError) -> None:
        n = self.refused[e.code] = self.refused.get(e.code, 0) + 1
        last, logged = self._warned.get(e.code, (-WARN_EVERY_S, 0))
        now = time.monotonic()
        if now - last >= WARN_EVERY_S:
            more = f" ({n - logged - 1} more {e.code.name} refusals since the last report)" if n - logged > 1 else ""
            log.warning("refused a %s request: %s%s", op, e, more)
            self._warned[e.code] = (now, n)

    def _dispatch(self, op: str, payload, key_session: int | None, owner: str):
        if op not in OPS:
            raise RequestError(p.EnvErrorCode.BAD_REQUEST, f"unknown operation {op!r}: use one of {', '.join(OPS)}")
        size = len(memoryview(payload))
        if size > self.max_request_bytes:
            raise RequestError(
                p.EnvErrorCode.TOO_LARGE,
                f"request of {size} bytes exceeds this server's limit of {self.max_request_bytes}",
            )
        try:
            req = p.decode_any(payload, self.max_request_bytes)
        except p.ProtocolError as e:
            raise RequestError(p.EnvErrorCode.BAD_REQUEST, str(e)) from None
        if not isinstance(req, OPS[op]):
            raise RequestError(
                p.EnvErrorCode.BAD_REQUEST,
                f"{type(req).__name__} sent to the {op!r} key, which takes {OPS[op].__name__}",
            )
        if isinstance(req, p.EnvOpen):
            return self._open(req, owner)
        if key_session is not None and req.session != key_session:
            raise RequestError(
                p.EnvErrorCode.BAD_REQUEST, f"a request for session {req.session:#x} on session {key_session:#x}'s key"
            )
        s = self._session(req.session, owner)
        s.last_used = time.monotonic()
        try:
            if isinstance(req, p.EnvAct):
                return self._act(s, req)
            if isinstance(req, p.EnvStep):
                return self._step(s, req)
            if isinstance(req, p.EnvReset):
                return self._reset(s, req)
        except EnvFailure as e:
            raise RequestError(e.code, str(e)) from None
        finally:
            self.last_step_s, s.batch.step_s = s.batch.step_s, 0.0
        self._close(s.id, "closed by its client")
        return p.EnvClosed()

    def _session(self, sid: int, owner: str) -> Session:
        s = self.sessions.get(sid)
        # Another client's session reads as unknown: the reply tells nobody that it exists.
        if s is None or s.owner != owner:
            raise RequestError(
                p.EnvErrorCode.UNKNOWN_SESSION,
                f"session {sid:#x} is not open on {self.server} for client {owner!r} (closed, timed out "
                f"after {self.session_timeout:g} s idle, never opened, or another client's)",
            )
        return s

    def _open(self, req: p.EnvOpen, owner: str) -> p.EnvSpec:
        self.reap()
        if len(self.sessions) >= self.max_sessions:
            raise RequestError(
                p.EnvErrorCode.SESSION_LIMIT,
                f"{self.server} has {len(self.sessions)} sessions open, its limit "
                f"(--max-sessions {self.max_sessions}); close one or wait for an idle one to time out",
            )
        mine = sum(s.owner == owner for s in self.sessions.values())
        if mine >= self.max_sessions_per_client:
            raise RequestError(
                p.EnvErrorCode.SESSION_LIMIT,
                f"client {owner!r} has {mine} sessions open on {self.server}, its limit "
                f"(--max-sessions-per-client {self.max_sessions_per_client}); close one first",
            )
        k = req.num_envs or self.num_envs
        if k > self.num_envs:
            raise RequestError(
                p.EnvErrorCode.BAD_REQUEST,
                f"{k} envs asked for; this server opens at most {self.num_envs} per session (--num-envs)",
            )
        sid = secrets.randbits(63) | 1
        self.sessions[sid] = Session(sid, owner, req.client, self._batch(k))
        log.info(
            "session %#x opened for client %r (%s): %d x %s%s (%d open)",
            sid,
            owner,
            req.client or "?",
            k,
            self.env_id,
            f" on {min(self.workers, k)} worker processes"
            if self.workers
            else f" on {min(self.threads, k)} threads"
            if self.threads > 1
            else "",
            len(self.sessions),
        )
        return p.EnvSpec(
            sid, self.env_id, k, self.wire_obs, self.wire_act, self.max_episode_steps, self.server, self.obs_layout
        )

    def _batch(self, k: int) -> EnvBatch:
        if self.workers:
            try:
                return WorkerBatch(
                    self.env_id,
                    self.env_kwargs,
                    k,
                    self.workers,
                    self.observation_space,
                    self.action_space,
                    self.step_timeout,
                )
            except EnvFailure as e:
                raise RequestError(e.code, str(e)) from None
            except OSError as e:  # no process or shared memory to be had: this request fails, not the server
                raise RequestError(p.EnvErrorCode.ENV_FAILURE, f"starting worker processes: {e}") from None
        envs = []
        try:
            for _ in range(k):
                envs.append(self._make())
        except Exception as e:  # the env's own constructor: report, do not die
            for env in envs:
                env.close()
            raise RequestError(p.EnvErrorCode.ENV_FAILURE, f"making {self.env_id}: {e}") from None
        if self.threads > 1:
            return ThreadBatch(envs, self.observation_space, self.action_space, self.threads)
        return EnvBatch(envs, self.observation_space, self.action_space)

    def _reset(self, s: Session, req: p.EnvReset) -> p.EnvResetReply:
        b = s.batch
        mask = np.ones(b.k, bool) if req.mask.size == 0 else np.asarray(req.mask, bool)
        if mask.size != b.k:
            raise RequestError(p.EnvErrorCode.BAD_REQUEST, f"mask has {mask.size} entries, the session {b.k} envs")
        try:
            options = json.loads(req.options) if req.options else None
        except json.JSONDecodeError as e:
            raise RequestError(p.EnvErrorCode.BAD_REQUEST, f"options are not JSON: {e}") from None
        except RecursionError:
            raise RequestError(p.EnvErrorCode.BAD_REQUEST, "options are nested too deeply to read") from None
        if options is not None and not isinstance(options, dict):
            raise RequestError(
                p.EnvErrorCode.BAD_REQUEST, f"options must be a JSON object, not {type(options).__name__}"
            )
        infos = b.reset(mask, req.seed, options)
        return p.EnvResetReply(b.k, self.obs_size, b.obs, infos)

    def _actions(self, b: EnvBatch, actions: np.ndarray) -> None:
        if actions.size != b.k * self.act_size:
            raise RequestError(
                p.EnvErrorCode.BAD_REQUEST,
                f"actions: expected {b.k} x {self.act_size} = {b.k * self.act_size} values "
                f"for {self.action_space}, got {actions.size}",
            )

    def _step(self, s: Session, req: p.EnvStep) -> p.EnvStepReply:
        b = s.batch
        self._actions(b, req.actions)
        infos, _ = b.step(req.actions, None, False)
        return p.EnvStepReply(b.k, self.obs_size, b.obs, b.rewards, b.terminated, b.truncated, infos)

    def _act(self, s: Session, req: p.EnvAct) -> p.EnvActed:
        b = s.batch
        self._actions(b, req.actions)
        if req.reset.size not in (0, b.k):
            raise RequestError(
                p.EnvErrorCode.BAD_REQUEST, f"reset has {req.reset.size} entries, the session {b.k} envs"
            )
        reset = req.reset.astype(bool) if req.reset.size and req.reset.any() else None  # None: step them all
        infos, final = b.step(req.actions, reset, req.autoreset)
        return p.EnvActed(req.seq, b.k, self.obs_size, b.obs, b.rewards, b.terminated, b.truncated, infos, final)

    # ------------------------------------------------------------------ lifetime

    def _close(self, sid: int, why: str) -> None:
        s = self.sessions.pop(sid)
        s.batch.close()
        log.info("session %#x (%s) %s (%d open)", sid, s.client or "?", why, len(self.sessions))

    def reap(self, now: float | None = None) -> int:
        """Closes sessions idle longer than the timeout; returns how many."""
        now = time.monotonic() if now is None else now
        idle = [sid for sid, s in self.sessions.items() if now - s.last_used > self.session_timeout]
        for sid in idle:
            self._close(sid, f"timed out after {self.session_timeout:g} s idle")
        return len(idle)

    def close(self) -> None:
        for sid in list(self.sessions):
            self._close(sid, "closed: the server is stopping")
