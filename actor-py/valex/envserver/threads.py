"""A session's K envs stepped on T threads of the server's process (``valex serve-env --threads T``).

MuJoCo's ``mj_step`` releases the GIL, so T threads stepping T shares of a batch of MuJoCo envs
run in parallel: on the 2-core Zen 4 VM the server handled 16 Hopper-v5 envs in 0.85 × the time
of 16 local steps on 2 threads, against 1.20 × on one (bench/results/env-server-rtt.json,
``k16_threads2_interleaved``). Threads cost a hand-off through a queue each way, where worker processes
(:mod:`~valex.envserver.workers`) cost a round trip between processes (200–450 µs a step on the
same kind of VM, bench/results/env-workers.json). Envs written in Python hold the GIL throughout
and gain nothing.

Each thread owns a contiguous share of the envs, an :class:`EnvBatch` over the batch's own rows
(as a worker's share is), and the calling thread steps the first share itself. The server keeps
everything else of :class:`EnvBatch` (action checks, liveness, finiteness, autoreset). When an
env fails, the other shares' envs have still stepped, as with workers.
"""

from __future__ import annotations

import queue
import threading

import gymnasium as gym
import numpy as np

from .batch import EnvBatch, EnvFailure


class ThreadBatch(EnvBatch):
    """``envs`` split over ``min(threads, K)`` shares, all but the first stepped by a thread of
    their own."""

    def __init__(self, envs: list, observation_space: gym.Space, action_space: gym.Space, threads: int):
        super().__init__(envs, observation_space, action_space)
        bounds = np.linspace(0, self.k, min(threads, self.k) + 1).round().astype(int).tolist()
        self._shares = [
            EnvBatch(
                envs[lo:hi],
                observation_space,
                action_space,
                arrays=(self.obs[lo:hi], self.rewards[lo:hi], self.terminated[lo:hi], self.truncated[lo:hi]),
                first=lo,
            )
            for lo, hi in zip(bounds, bounds[1:], strict=False)
        ]
        self._bounds = list(zip(bounds, bounds[1:], strict=False))
        # One inbox and one outbox per extra share: SimpleQueue's get waits without the GIL.
        self._boxes: list[tuple[queue.SimpleQueue, queue.SimpleQueue]] = [
            (queue.SimpleQueue(), queue.SimpleQueue()) for _ in self._shares[1:]
        ]
        self._threads = [
            threading.Thread(target=_serve, args=boxes, name=f"valex-env-share-{lo}-{hi - 1}", daemon=True)
            for boxes, (lo, hi) in zip(self._boxes, self._bounds[1:], strict=True)
        ]
        for t in self._threads:
            t.start()

    @property
    def shares(self) -> list:
        """``(first env, end)`` of each share, the calling thread's first."""
        return list(self._bounds)

    def _run(self, jobs: list) -> list:
        """``jobs[i]``: (method name, args) for share i, or None; runs them all, the first share's
        on this thread, and returns their results. The first env failure (by env) is raised once
        every share has answered, with its index in the session."""
        for (inbox, _), share, job in zip(self._boxes, self._shares[1:], jobs[1:], strict=True):
            if job is not None:
                inbox.put((share, *job))
        results = [_call(self._shares[0], *jobs[0]) if jobs[0] is not None else None]
        for (_, outbox), job in zip(self._boxes, jobs[1:], strict=True):
            results.append(outbox.get() if job is not None else None)
        step_s, failure = 0.0, None
        for (lo, _), result in zip(self._bounds, results, strict=True):
            if result is None:
                continue
            kind, value, secs = result
            step_s = max(step_s, secs)  # the envs' time, in parallel: the slowest share's
            if kind == "fail" and failure is None:
                failure = EnvFailure(value.code, str(value), env=None if value.env is None else lo + value.env)
            elif kind == "error":
                raise value  # a defect, not the env's: the request fails loudly
        self.step_s += step_s
        if failure is not None:
            raise failure
        return [None if r is None else r[1] for r in results]

    def _reset_rows(self, rows: list, seeds: list | None, options: dict | None) -> list:
        jobs, picks = [], []
        for lo, hi in self._bounds:
            mine = [j for j, i in enumerate(rows) if lo <= i < hi]
            picks.append(mine)
            seeds_mine = None if seeds is None else [seeds[j] for j in mine]
            jobs.append(("_reset_rows", ([rows[j] - lo for j in mine], seeds_mine, options)) if mine else None)
        infos = [None] * len(rows)
        for mine, got in zip(picks, self._run(jobs), strict=True):
            for j, info in zip(mine, got or (), strict=True):
                infos[j] = info
        return infos

    def _step_rows(self, acts: np.ndarray, reset: np.ndarray | None) -> tuple[list, list]:
        jobs = [("_step_rows", (acts[lo:hi], None if reset is None else reset[lo:hi])) for lo, hi in self._bounds]
        infos, ended = [], []
        for (lo, _), (share_infos, share_ended) in zip(self._bounds, self._run(jobs), strict=True):
            infos += share_infos
            ended += [lo + i for i in share_ended]
        return infos, ended

    def close(self) -> None:
        for inbox, _ in self._boxes:
            inbox.put(None)
        for t in self._threads:
            t.join()
        super().close()


def _call(share: EnvBatch, method: str, args: tuple) -> tuple:
    """``(kind, value, seconds in the envs' own calls)``: "ok" and the result, "fail" and the
    :class:`EnvFailure`, or "error" and anything else raised."""
    share.step_s = 0.0
    try:
        return "ok", getattr(share, method)(*args), share.step_s
    except EnvFailure as e:
        return "fail", e, share.step_s
    except BaseException as e:  # handed to the serving thread, which raises it: never a hang
        return "error", e, share.step_s


def _serve(inbox: queue.SimpleQueue, outbox: queue.SimpleQueue) -> None:
    while (job := inbox.get()) is not None:
        outbox.put(_call(*job))
