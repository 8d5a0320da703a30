"""Collects Rollout chunks: T steps of K environments with a Behaviour, into preallocated arrays.

Episodes run across chunks (a chunk's ``obs[0]`` is the previous chunk's ``obs[T]``), so no step is
lost or duplicated at a chunk boundary and every chunk has exactly T·K transitions. The env is a
SAME_STEP vector env (:mod:`valex.envs`): ``obs[t+1]`` is the reset observation where step t ended
an episode, and the true final observation goes to ``final_obs`` in (t, k) order.
No networking here: finished episodes go to a callback, the chunk is returned to the caller.
"""

from __future__ import annotations

from typing import Callable, Optional

import numpy as np

from .envs import EnvSpec
from .policy import Behaviour
from .protocol import EpisodeStats, Rollout

_F32, _U8 = np.float32, np.uint8
POLL_EVERY = 64  # steps between calls of the poll callback inside a chunk


class _Buffers:
    """One chunk's arrays, reused chunk after chunk (encode copies them into the payload)."""

    def __init__(self, t: int, k: int, d: int, a: int):
        self.t = t
        self.obs = np.zeros((t + 1, k, d), _F32)
        self.actions = np.zeros((t, k, a), _F32)
        self.behavior_logp = np.zeros((t, k), _F32)
        self.selected = np.zeros((t, k), _U8)
        self.kl = np.zeros((t, k), _F32)
        self.rewards = np.zeros((t, k), _F32)
        self.terminated = np.zeros((t, k), _U8)
        self.truncated = np.zeros((t, k), _U8)
        self.final_obs = np.zeros((t * k, d), _F32)


class Collector:
    """Owns the vector env's running state: the current observation and each env's episode."""

    def __init__(self, envs, first_obs: np.ndarray, spec: EnvSpec, actor_id: str, seed: int,
                 on_episode: Callable[[EpisodeStats], None]):
        self.envs, self.spec, self.actor_id, self.on_episode = envs, spec, actor_id, on_episode
        self.k = envs.num_envs
        # Action noise has its own stream, independent of the envs' seeds (seed + i).
        self.rng = np.random.default_rng(np.random.SeedSequence([seed, 0x5EED]))
        self.last_obs = np.asarray(first_obs, _F32).reshape(self.k, spec.obs_dim).copy()
        self.chunk_seq = 0
        # Each env's running episode: totals carried from earlier chunks, and the row of this chunk
        # where its steps begin; summed from the chunk's arrays only when it ends (not per step).
        self.carry_return = np.zeros(self.k, np.float64)
        self.carry_length = np.zeros(self.k, np.int64)
        self.carry_exploit = np.zeros(self.k, np.int64)
        self.start = np.zeros(self.k, np.int64)
        self._buf: Optional[_Buffers] = None

    def collect(self, behaviour: Behaviour, t: int, poll: Optional[Callable[[], None]] = None) -> Rollout:
        """Steps ``t`` times; returns a Rollout whose arrays stay valid until the next call.
        ``poll`` (e.g. control handling, which may raise to abort) runs every POLL_EVERY steps."""
        if self._buf is None or self._buf.t != t:
            self._buf = _Buffers(t, self.k, self.spec.obs_dim, self.spec.act_dim)
        b = self._buf
        low, high = self.spec.act_low, self.spec.act_high
        b.obs[0] = self.last_obs
        n_final = 0
        for i in range(t):
            a, logp, sel, kl = behaviour.act(b.obs[i], self.rng)
            b.actions[i] = a
            b.behavior_logp[i] = logp
            b.selected[i] = sel
            b.kl[i] = kl
            obs, rew, term, trunc, info = self.envs.step(np.minimum(np.maximum(a, low), high))
            b.obs[i + 1] = obs
            b.rewards[i] = rew
            b.terminated[i] = term
            b.truncated[i] = trunc
            if "final_obs" in info:
                for k in np.flatnonzero(term | trunc):
                    b.final_obs[n_final] = info["final_obs"][k]
                    n_final += 1
                    self._end_episode(b, i, k, info, behaviour.version)
            if poll is not None and i % POLL_EVERY == POLL_EVERY - 1:
                poll()
        self.last_obs[:] = b.obs[t]
        for k in range(self.k):
            self._carry(b, t, k)
        self.start[:] = 0
        final_obs = b.final_obs[:n_final]
        rollout = Rollout(self.actor_id, behaviour.version, self.chunk_seq, t, self.k, self.spec.obs_dim,
                          self.spec.act_dim, b.obs, b.actions, b.behavior_logp, b.selected, b.kl, b.rewards,
                          b.terminated, b.truncated, final_obs)
        self.chunk_seq += 1
        return rollout

    def _carry(self, b: _Buffers, end: int, k: int) -> None:
        """Adds env k's rows start..end (exclusive) of this chunk to its running episode."""
        rows = slice(self.start[k], end)
        self.carry_return[k] += b.rewards[rows, k].sum(dtype=np.float64)
        self.carry_length[k] += end - self.start[k]
        self.carry_exploit[k] += int(np.count_nonzero(b.selected[rows, k] == 0))

    def _end_episode(self, b: _Buffers, i: int, k: int, info: dict, version: int) -> None:
        self._carry(b, i + 1, k)
        length = int(self.carry_length[k])
        self.on_episode(EpisodeStats(self.actor_id, version, k, float(self.carry_return[k]), length,
                                     final_success(info, k), float(self.carry_exploit[k]) / length, None))
        self.carry_return[k] = 0.0
        self.carry_length[k] = 0
        self.carry_exploit[k] = 0
        self.start[k] = i + 1


def final_success(info: dict, k: int) -> Optional[bool]:
    """``info["is_success"]`` of env k's last step (SAME_STEP keeps it under ``final_info``), or
    None when the env does not report success."""
    final = info.get("final_info", {})
    if "is_success" in final and final.get("_is_success", np.ones(k + 1, bool))[k]:
        return bool(final["is_success"][k])
    return None
