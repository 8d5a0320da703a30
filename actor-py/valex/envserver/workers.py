"""A session's K envs stepped by W worker processes (``valex serve-env --workers W``).

Each worker owns a contiguous share of the envs, so on a host with cores to spare the envs of one
request step in parallel; it writes observations, rewards and flags straight into the batch's
shared memory, so the server's reply is encoded from the same arrays as without workers, with no
copy. The server keeps everything else of :class:`EnvBatch` (action checks, liveness, finiteness,
autoreset): only the envs' own ``step``/``reset`` calls go to the workers, to all at once, and it
waits for every worker before it answers. The one difference from in-process stepping: when an env
fails, the envs of the other workers have still stepped (in process, the envs after it have not);
the failed env needs a reset either way.
"""

from __future__ import annotations

import contextlib
import multiprocessing as mp
from multiprocessing import shared_memory

import gymnasium as gym
import numpy as np

from .. import protocol as p
from .batch import EnvBatch, EnvFailure, batch_arrays, batch_nbytes

_CTX = mp.get_context("spawn")  # the server runs zenoh's threads: a fork would copy their locks


def _flat_size(space: gym.Space) -> int:
    return int(np.prod(space.shape, dtype=np.int64)) if isinstance(space, gym.spaces.Box) else 1


class WorkerBatch(EnvBatch):
    """K envs of ``env_id`` split over ``min(workers, K)`` processes; raises :class:`EnvFailure`
    when a worker cannot make its envs."""

    def __init__(
        self,
        env_id: str,
        env_kwargs: dict,
        k: int,
        workers: int,
        observation_space: gym.Space,
        action_space: gym.Space,
        step_timeout: float | None = None,
    ):
        obs_size = _flat_size(observation_space)
        self._shm = shared_memory.SharedMemory(create=True, size=max(1, batch_nbytes(k, obs_size)))
        super().__init__([None] * k, observation_space, action_space, arrays=batch_arrays(self._shm.buf, k, obs_size))
        bounds = np.linspace(0, k, min(workers, k) + 1).round().astype(int).tolist()
        self._workers: list = []  # (first env, end, process, connection)
        self._broken: str | None = None
        # Seconds a worker may take over a step or reset once its envs are made (None: no limit).
        self._timeout: float | None = None
        try:
            for lo, hi in zip(bounds, bounds[1:], strict=False):
                mine, theirs = _CTX.Pipe()
                proc = _CTX.Process(
                    target=_serve,
                    args=(theirs, env_id, env_kwargs, lo, hi, k, obs_size, self._shm.name),
                    name=f"valex-env-worker-{lo}-{hi - 1}",
                    daemon=True,  # a server that exits takes its workers along
                )
                proc.start()
                theirs.close()
                self._workers.append((lo, hi, proc, mine))
            for w in self._workers:
                self._recv(w)  # each says it made its envs, or why not
        except BaseException:
            self.close()
            raise
        self._timeout = step_timeout

    @property
    def processes(self) -> list:
        return [proc for _, _, proc, _ in self._workers]

    def _recv(self, worker) -> tuple:
        lo, hi, proc, conn = worker
        try:
            if self._timeout is not None and not conn.poll(self._timeout):
                # A hung env holds the serving thread, and with it every session and zenoh's
                # keep-alive: its worker is stopped and only this session fails.
                proc.kill()
                proc.join()
                self._broken = (
                    f"envs {lo}..{hi - 1} did not answer within {self._timeout:g} s (--step-timeout): "
                    "their worker process was stopped"
                )
                for i in range(lo, hi):
                    self.live[i] = False
                raise EnvFailure(p.EnvErrorCode.ENV_FAILURE, self._broken)
            reply = conn.recv()
        except (EOFError, OSError):
            proc.join(1.0)
            self._broken = f"the worker process of envs {lo}..{hi - 1} died (exit code {proc.exitcode})"
        else:
            if reply[0] != "error":
                return reply
            self._broken = reply[1]
        for i in range(lo, hi):
            self.live[i] = False
        raise EnvFailure(p.EnvErrorCode.ENV_FAILURE, self._broken)

    def _check(self) -> None:
        if self._broken is not None:
            raise EnvFailure(p.EnvErrorCode.ENV_FAILURE, f"{self._broken}: open a new session")

    def reset(self, mask: np.ndarray, seed: int | None, options: dict | None) -> list:
        self._check()
        return super().reset(mask, seed, options)

    def step(self, flat_actions: np.ndarray, reset: np.ndarray | None, autoreset: bool) -> tuple:
        self._check()  # before the liveness check, which would only say the envs need a reset
        return super().step(flat_actions, reset, autoreset)

    def _send(self, worker, message: tuple) -> None:
        self._check()
        try:
            worker[3].send(message)
        except OSError as e:
            self._recv(worker)  # names the dead worker (raises)
            raise EnvFailure(p.EnvErrorCode.ENV_FAILURE, f"could not reach the worker of envs {worker[0]}..") from e

    def _gather(self, sent: list) -> list:
        """The replies of the workers ``sent`` to; the first env failure (by env) raised after all
        have answered, so no reply is left in a pipe."""
        replies, failure, step_s = [], None, 0.0
        for w in sent:
            reply = self._recv(w)
            if reply[0] == "fail":
                _, code, message, env = reply
                if failure is None:
                    failure = EnvFailure(code, message, env=w[0] + env)
            else:
                replies.append((w, reply[1], reply[2]))
                step_s = max(step_s, reply[3])  # the envs' time, parallel: the slowest worker's
        self.step_s += step_s
        if failure is not None:
            raise failure
        return replies

    def _reset_rows(self, rows: list, seeds: list | None, options: dict | None) -> list:
        sent = []
        for w in self._workers:
            lo, hi = w[0], w[1]
            mine = [j for j, i in enumerate(rows) if lo <= i < hi]
            if mine:
                self._send(
                    w,
                    (
                        "reset",
                        [rows[j] - lo for j in mine],
                        None if seeds is None else [seeds[j] for j in mine],
                        options,
                    ),
                )
                sent.append(w)
        replies = self._gather(sent)
        by_env = {}
        for (lo, _, _, _), infos, local_rows in replies:
            by_env.update({lo + i: info for i, info in zip(local_rows, infos, strict=True)})
        return [by_env[i] for i in rows]

    def _step_rows(self, acts: np.ndarray, reset: np.ndarray | None) -> tuple[list, list]:
        for w in self._workers:
            lo, hi = w[0], w[1]
            self._send(w, ("step", acts[lo:hi], None if reset is None else reset[lo:hi]))
        replies = self._gather(self._workers)
        infos, ended = ["{}"] * self.k, []
        for (lo, hi, _, _), winfos, wended in replies:
            infos[lo:hi] = winfos
            ended += [lo + i for i in wended]
        return infos, ended

    def close(self) -> None:
        for _, _, _, conn in self._workers:
            with contextlib.suppress(OSError):
                conn.send(("close",))
        for _, _, proc, conn in self._workers:
            proc.join(5.0)
            if proc.is_alive():
                proc.kill()
                proc.join()
            conn.close()
        self._workers = []
        self.obs = self.rewards = self.terminated = self.truncated = None
        self._obs_rows, self._obs_flat, self._no_final = [], None, None
        self._shm.unlink()
        with contextlib.suppress(BufferError):  # a reply still holds a view; the mapping goes with it
            self._shm.close()


def _serve(conn, env_id: str, env_kwargs: dict, lo: int, hi: int, k: int, obs_size: int, shm_name: str) -> None:
    """A worker: makes envs ``lo..hi-1`` of the session, then steps and resets them on request."""
    import signal

    from ..envs import flatten_structured, gym_make

    # Ctrl-C reaches the whole process group: the server stops its workers itself (or they see its
    # pipe close), so they ignore it rather than print a traceback each.
    signal.signal(signal.SIGINT, signal.SIG_IGN)

    shm = shared_memory.SharedMemory(name=shm_name)
    envs = []
    batch: EnvBatch | None = None
    try:
        try:
            envs = [flatten_structured(gym_make(env_id, **env_kwargs)) for _ in range(lo, hi)]
        except Exception as e:
            conn.send(("error", f"making {env_id} in the worker of envs {lo}..{hi - 1}: {e}"))
            return
        obs, rewards, term, trunc = batch_arrays(shm.buf, k, obs_size)
        batch = EnvBatch(
            envs,
            envs[0].observation_space,
            envs[0].action_space,
            arrays=(obs[lo:hi], rewards[lo:hi], term[lo:hi], trunc[lo:hi]),
            first=lo,
        )
        del obs, rewards, term, trunc
        conn.send(("ready",))
        while True:
            try:
                msg = conn.recv()
            except (EOFError, OSError):  # the server went
                return
            if msg[0] == "close":
                return
            batch.step_s = 0.0
            try:
                if msg[0] == "step":
                    infos, ended = batch._step_rows(msg[1], msg[2])
                    conn.send(("ok", infos, ended, batch.step_s))
                else:
                    infos = batch._reset_rows(msg[1], msg[2], msg[3])
                    conn.send(("ok", infos, msg[1], batch.step_s))
            except EnvFailure as e:
                conn.send(("fail", e.code, str(e), e.env))
    finally:
        for env in envs:
            env.close()
        batch = None
        with contextlib.suppress(BufferError):
            shm.close()
