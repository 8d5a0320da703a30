"""The environment server's sessions and request handling (docs/design.md §4 "Environment server").

:class:`EnvServer` turns request bytes into reply bytes and never touches the network: the zenoh
side (:mod:`valex.envserver.serve`) calls :meth:`EnvServer.handle` for every query, under one
lock, so envs are stepped by one thread at a time. Each session owns its K env instances; a
session idle for ``session_timeout`` seconds is closed, so a client that vanished does not keep
its envs forever.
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
from typing import Optional

import gymnasium as gym
import numpy as np

from .. import protocol as p
from .. import register_envs
from . import spaces

log = logging.getLogger("valex.serve-env")
WARN_EVERY_S = 60.0  # a refused request is logged once a minute per error code, then counted

OPS = {"spec": p.EnvOpen, "reset": p.EnvReset, "step": p.EnvStep, "close": p.EnvClose}


class RequestError(Exception):
    """A refused request: becomes an ``EnvError`` reply."""

    def __init__(self, code: p.EnvErrorCode, message: str):
        super().__init__(message)
        self.code = code


@dataclass
class Session:
    id: int
    client: str
    envs: list
    obs: np.ndarray  # (K, obs flat size) f64: each env's latest observation
    live: np.ndarray  # (K,) bool: reset since its episode last ended
    last_used: float = field(default_factory=time.monotonic)

    def close(self) -> None:
        for env in self.envs:
            env.close()


class EnvServer:
    def __init__(
        self,
        env_id: str,
        name: str,
        num_envs: int = 1,
        max_sessions: int = 8,
        session_timeout: float = 300.0,
        max_request_bytes: int = 16 << 20,
        env_kwargs: Optional[dict] = None,
    ):
        if num_envs < 1 or max_sessions < 1 or session_timeout <= 0 or max_request_bytes < p.HEADER_LEN:
            raise ValueError(
                f"--num-envs {num_envs} / --max-sessions {max_sessions}: both must be at least 1; "
                f"--session-timeout {session_timeout} / --max-request-bytes {max_request_bytes}: "
                f"positive, the latter at least {p.HEADER_LEN}"
            )
        self.env_id, self.name, self.num_envs = env_id, name, num_envs
        self.max_sessions, self.session_timeout, self.max_request_bytes = (
            max_sessions,
            session_timeout,
            max_request_bytes,
        )
        self.env_kwargs = dict(env_kwargs or {})
        self.sessions: dict[int, Session] = {}
        self.refused: dict[p.EnvErrorCode, int] = {}  # per code, since the server started
        self.requests = 0
        self._handle_s: deque = deque(maxlen=100_000)  # the latest requests' handling times
        self._warned: dict[p.EnvErrorCode, tuple[float, int]] = {}  # code -> (last logged, count then)
        self.server = f"{name} on {socket.gethostname()} (pid {os.getpid()})"
        probe = self._make()  # fail before serving: bad id, kwargs or spaces
        try:
            self.observation_space, self.action_space = probe.observation_space, probe.action_space
            self.wire_obs = spaces.to_wire(self.observation_space, f"{env_id}: observation space")
            self.wire_act = spaces.to_wire(self.action_space, f"{env_id}: action space")
            self.max_episode_steps = probe.spec.max_episode_steps if probe.spec is not None else None
        finally:
            probe.close()
        self.obs_size = p.space_flat_size(self.wire_obs)
        self.act_size = p.space_flat_size(self.wire_act)

    def _make(self) -> gym.Env:
        register_envs()
        try:
            return gym.make(self.env_id, **self.env_kwargs)
        except gym.error.Error as e:
            raise ValueError(f"cannot make environment {self.env_id!r}: {e}") from None

    # ------------------------------------------------------------------ requests

    def handle(self, op: str, payload) -> tuple[bool, bytes]:
        """``(ok, reply bytes)`` for one request sent to ``…/env/<name>/<op>``; never raises for
        anything a client sends."""
        start = time.perf_counter()
        self.requests += 1
        try:
            return True, p.encode(self._dispatch(op, payload))
        except RequestError as e:
            self._refused(op, e)
            return False, p.encode(p.EnvError(e.code, str(e)))
        finally:
            self._handle_s.append(time.perf_counter() - start)

    def handling_us(self) -> Optional[tuple[float, float]]:
        """p50 and p99 of the latest requests' handling time (decode, envs, encode) in µs."""
        if not self._handle_s:
            return None
        q = np.percentile(np.asarray(self._handle_s) * 1e6, [50, 99])
        return float(q[0]), float(q[1])

    def _refused(self, op: str, e: RequestError) -> None:
        n = self.refused[e.code] = self.refused.get(e.code, 0) + 1
        last, logged = self._warned.get(e.code, (-WARN_EVERY_S, 0))
        now = time.monotonic()
        if now - last >= WARN_EVERY_S:
            more = f" ({n - logged - 1} more {e.code.name} refusals since the last report)" if n - logged > 1 else ""
            log.warning("refused a %s request: %s%s", op, e, more)
            self._warned[e.code] = (now, n)

    def _dispatch(self, op: str, payload):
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
            return self._open(req)
        s = self._session(req.session)
        s.last_used = time.monotonic()
        if isinstance(req, p.EnvReset):
            return self._reset(s, req)
        if isinstance(req, p.EnvStep):
            return self._step(s, req)
        self._close(s.id, "closed by its client")
        return p.EnvClosed()

    def _session(self, sid: int) -> Session:
        s = self.sessions.get(sid)
        if s is None:
            raise RequestError(
                p.EnvErrorCode.UNKNOWN_SESSION,
                f"session {sid:#x} is not open on {self.server} (closed, timed out after "
                f"{self.session_timeout:g} s idle, or never opened)",
            )
        return s

    def _open(self, req: p.EnvOpen) -> p.EnvSpec:
        self.reap()
        if len(self.sessions) >= self.max_sessions:
            raise RequestError(
                p.EnvErrorCode.SESSION_LIMIT,
                f"{self.server} has {len(self.sessions)} sessions open, its limit "
                f"(--max-sessions {self.max_sessions}); close one or wait for an idle one to time out",
            )
        k = req.num_envs or self.num_envs
        if k > self.num_envs:
            raise RequestError(
                p.EnvErrorCode.BAD_REQUEST,
                f"{k} envs asked for; this server opens at most {self.num_envs} per session (--num-envs)",
            )
        envs = []
        try:
            for _ in range(k):
                envs.append(self._make())
        except Exception as e:  # the env's own constructor: report, do not die
            for env in envs:
                env.close()
            raise RequestError(p.EnvErrorCode.ENV_FAILURE, f"making {self.env_id}: {e}") from None
        sid = secrets.randbits(63) | 1
        self.sessions[sid] = Session(sid, req.client, envs, np.zeros((k, self.obs_size)), np.zeros(k, bool))
        log.info(
            "session %#x opened for %s: %d x %s (%d open)", sid, req.client or "?", k, self.env_id, len(self.sessions)
        )
        return p.EnvSpec(sid, self.env_id, k, self.wire_obs, self.wire_act, self.max_episode_steps, self.server)

    def _reset(self, s: Session, req: p.EnvReset) -> p.EnvResetReply:
        k = len(s.envs)
        mask = np.ones(k, bool) if req.mask.size == 0 else np.asarray(req.mask, bool)
        if mask.size != k:
            raise RequestError(p.EnvErrorCode.BAD_REQUEST, f"mask has {mask.size} entries, the session {k} envs")
        try:
            options = json.loads(req.options) if req.options else None
        except json.JSONDecodeError as e:
            raise RequestError(p.EnvErrorCode.BAD_REQUEST, f"options are not JSON: {e}") from None
        if options is not None and not isinstance(options, dict):
            raise RequestError(
                p.EnvErrorCode.BAD_REQUEST, f"options must be a JSON object, not {type(options).__name__}"
            )
        infos = ["{}"] * k
        for i in np.flatnonzero(mask):
            seed = None if req.seed is None else (req.seed + int(i)) % 2**64
            try:
                obs, info = s.envs[i].reset(seed=seed, options=options)
            except Exception as e:
                s.live[i] = False
                raise RequestError(
                    p.EnvErrorCode.ENV_FAILURE, f"env {i}: reset raised {type(e).__name__}: {e}"
                ) from None
            s.obs[i] = self._observation(obs, i)
            s.live[i] = True
            infos[i] = spaces.info_json(info)
        return p.EnvResetReply(k, self.obs_size, s.obs, infos)

    def _step(self, s: Session, req: p.EnvStep) -> p.EnvStepReply:
        k = len(s.envs)
        if req.actions.size != k * self.act_size:
            raise RequestError(
                p.EnvErrorCode.BAD_REQUEST,
                f"actions: expected {k} x {self.act_size} = {k * self.act_size} values "
                f"for {self.action_space}, got {req.actions.size}",
            )
        if not s.live.all():
            raise RequestError(
                p.EnvErrorCode.NOT_RESET,
                f"envs {np.flatnonzero(~s.live).tolist()} have no episode running: reset them first",
            )
        rows = req.actions.reshape(k, self.act_size)
        for i in range(k):
            try:
                spaces.check_action(self.action_space, rows[i], i)
            except ValueError as e:
                raise RequestError(p.EnvErrorCode.BAD_REQUEST, str(e)) from None
        rewards, term, trunc, infos = np.zeros(k), np.zeros(k, np.uint8), np.zeros(k, np.uint8), ["{}"] * k
        for i, env in enumerate(s.envs):
            try:
                obs, r, te, tr, info = env.step(spaces.value_of(self.action_space, rows[i]))
            except Exception as e:
                s.live[i] = False
                raise RequestError(
                    p.EnvErrorCode.ENV_FAILURE, f"env {i}: step raised {type(e).__name__}: {e}"
                ) from None
            s.obs[i] = self._observation(obs, i)
            if not np.isfinite(r):
                s.live[i] = False
                raise RequestError(p.EnvErrorCode.ENV_FAILURE, f"env {i}: reward {r} is not finite")
            rewards[i], term[i], trunc[i] = r, te, tr
            infos[i] = spaces.info_json(info)
            if te or tr:
                s.live[i] = False
        return p.EnvStepReply(k, self.obs_size, s.obs, rewards, term, trunc, infos)

    def _observation(self, obs, i: int) -> np.ndarray:
        row = spaces.flat_value(obs)
        if row.size != self.obs_size or not np.isfinite(row).all():
            raise RequestError(
                p.EnvErrorCode.ENV_FAILURE,
                f"env {i}: observation of {row.size} values (space: {self.obs_size}) or not finite",
            )
        return row

    # ------------------------------------------------------------------ lifetime

    def _close(self, sid: int, why: str) -> None:
        s = self.sessions.pop(sid)
        s.close()
        log.info("session %#x (%s) %s (%d open)", sid, s.client or "?", why, len(self.sessions))

    def reap(self, now: Optional[float] = None) -> int:
        """Closes sessions idle longer than the timeout; returns how many."""
        now = time.monotonic() if now is None else now
        idle = [sid for sid, s in self.sessions.items() if now - s.last_used > self.session_timeout]
        for sid in idle:
            self._close(sid, f"timed out after {self.session_timeout:g} s idle")
        return len(idle)

    def close(self) -> None:
        for sid in list(self.sessions):
            self._close(sid, "closed: the server is stopping")
