"""Collects Rollout chunks: T steps of K environments with a Behaviour, into preallocated arrays.

Episodes run across chunks (a chunk's ``obs[0]`` is the previous chunk's ``obs[T]``), so no step is
lost or duplicated at a chunk boundary and every chunk has exactly T·K transitions. The env is a
:class:`~valex.envs.SameStepVectorEnv`, which writes each step straight into the chunk's rows:
``obs[t+1]`` is the reset observation where step t ended an episode, and the true final
observation goes to ``final_obs`` in (t, k) order.
No networking here: finished episodes go to a callback, the chunk is returned to the caller.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from .envs import SUCCESS_KEYS, EnvSpec
from .policy import Behaviour, SelectorHold
from .protocol import EpisodeStats, Rollout

_F32, _U8 = np.float32, np.uint8
POLL_EVERY = 64  # steps between calls of the poll callback inside a chunk


class _Buffers:
    """One chunk's arrays, reused chunk after chunk (encode copies them into the payload), and per
    step the views the loop writes through, made once: at K = 1 the loop's cost is its count of
    numpy calls and indexing operations, not the bytes it moves."""

    def __init__(self, t: int, k: int, d: int, a: int, select: bool):
        # Per method kind too: M1 never writes selected (finish zeroes it only at the chunk's end),
        # so episodes ending mid-chunk must not see a selector run's values.
        self.t, self.select = t, select
        self.obs = np.zeros((t + 1, k, d), _F32)
        self.actions = np.zeros((t, k, a), _F32)
        self.behavior_logp = np.zeros((t, k), _F32)
        self.selected = np.zeros((t, k), _U8)
        self.kl = np.zeros((t, k), _F32)
        self.rewards = np.zeros((t, k), _F32)
        self.terminated = np.zeros((t, k), _U8)
        self.truncated = np.zeros((t, k), _U8)
        self.final_obs = np.zeros((t * k, d), _F32)
        self.noise = np.zeros((t, k, a), _F32)
        self.steps = [
            (
                self.obs[i],
                self.noise[i],
                (self.actions[i], self.selected[i], self.kl[i]),
                (self.obs[i + 1], self.rewards[i], self.terminated[i], self.truncated[i]),
            )
            for i in range(t)
        ]


class Collector:
    """Owns the vector env's running state: the current observation and each env's episode."""

    def __init__(
        self,
        envs,
        first_obs: np.ndarray,
        spec: EnvSpec,
        actor_id: str,
        seed: int,
        on_episode: Callable[[EpisodeStats], None],
    ):
        self.envs, self.spec, self.actor_id, self.on_episode = envs, spec, actor_id, on_episode
        self.k = envs.num_envs
        # Action noise has its own stream, independent of the envs' seeds (seed + i).
        self.rng = np.random.default_rng(np.random.SeedSequence([seed, 0x5EED]))
        self.last_obs = np.asarray(first_obs, _F32).reshape(self.k, spec.obs_dim).copy()
        self.chunk_seq = 0
        # Each env's running episode: totals carried from earlier chunks, and the row of this chunk
        # where its steps begin; summed from the chunk's arrays only when it ends (not per step).
        # Python lists: scalar access to them is several times cheaper than to numpy arrays.
        self.carry_return = [0.0] * self.k
        self.carry_length = [0] * self.k
        self.carry_explored = [0] * self.k
        self.start = [0] * self.k
        # Bounds shaped like the batch, and distinct in/out arrays: the clip stays two ≈0.3 µs ufunc
        # calls (np.clip costs ≈2 µs; broadcasting or an in-place 1-element array ≈0.8 µs each).
        self._low, self._high = (np.tile(v, (self.k, 1)) for v in (spec.act_low, spec.act_high))
        self._raised = np.zeros((self.k, spec.act_dim), _F32)
        self._clipped = np.zeros((self.k, spec.act_dim), _F32)
        self._buf: _Buffers | None = None
        # Held selector choices (Weights.segment ≠ 1), kept across chunks and weights updates.
        self.hold = SelectorHold(self.k)

    def collect(self, behaviour: Behaviour, t: int, poll: Callable[[], None] | None = None) -> Rollout:
        """Steps ``t`` times; returns a Rollout whose arrays stay valid until the next call.
        ``poll`` (e.g. control handling, which may raise to abort) runs every POLL_EVERY steps."""
        if self._buf is None or (self._buf.t, self._buf.select) != (t, behaviour.select):
            self._buf = _Buffers(t, self.k, self.spec.obs_dim, self.spec.act_dim, behaviour.select)
        b = self._buf
        decide, step = behaviour.decide, self.envs.step
        if behaviour.segment != 1:
            hold, held = self.hold, behaviour.decide_held

            def decide(obs, z, out):
                held(obs, z, out, hold)

        low, high, raised, clipped = self._low, self._high, self._raised, self._clipped
        b.obs[0] = self.last_obs
        self.rng.standard_normal(dtype=_F32, out=b.noise)  # the same stream as a draw per step
        n_final = 0
        for i, (obs, z, out, env_out) in enumerate(b.steps):
            decide(obs, z, out)
            np.maximum(out[0], low, out=raised)
            np.minimum(raised, high, out=clipped)
            info = step(clipped, env_out)[4]
            if info:
                for k in np.flatnonzero(info["_final_obs"]):
                    b.final_obs[n_final] = info["final_obs"][k]
                    n_final += 1
                    self._end_episode(b, i, k, info, behaviour.version)
            if poll is not None and i % POLL_EVERY == POLL_EVERY - 1:
                poll()
        behaviour.finish(b.noise, b.selected, b.kl, b.behavior_logp)
        self.last_obs[:] = b.obs[t]
        for k in range(self.k):
            self._carry(b, t, k)
        self.start = [0] * self.k
        final_obs = b.final_obs[:n_final]
        rollout = Rollout(
            self.actor_id,
            behaviour.version,
            self.chunk_seq,
            t,
            self.k,
            self.spec.obs_dim,
            self.spec.act_dim,
            b.obs,
            b.actions,
            b.behavior_logp,
            b.selected,
            b.kl,
            b.rewards,
            b.terminated,
            b.truncated,
            final_obs,
        )
        self.chunk_seq += 1
        return rollout

    def _carry(self, b: _Buffers, end: int, k: int) -> None:
        """Adds env k's rows start..end (exclusive) of this chunk to its running episode."""
        start = self.start[k]
        self.carry_return[k] += float(b.rewards[start:end, k].sum(dtype=np.float64))
        self.carry_length[k] += end - start
        self.carry_explored[k] += int(np.count_nonzero(b.selected[start:end, k]))

    def _end_episode(self, b: _Buffers, i: int, k: int, info: dict, version: int) -> None:
        self._carry(b, i + 1, k)
        length = self.carry_length[k]
        self.on_episode(
            EpisodeStats(
                self.actor_id,
                version,
                k,
                self.carry_return[k],
                length,
                final_success(info, k),
                (length - self.carry_explored[k]) / length,
                None,
            )
        )
        self.carry_return[k], self.carry_length[k], self.carry_explored[k] = 0.0, 0, 0
        self.hold.end_episode(k)
        self.start[k] = i + 1


def final_success(info: dict, k: int) -> bool | None:
    """``info["is_success"]`` (or the mazes' ``info["success"]``, :data:`~valex.envs.SUCCESS_KEYS`)
    of env k's last step (SAME_STEP keeps it under ``final_info``), or None when the env does not
    report success."""
    final = info.get("final_info", {})
    for key in SUCCESS_KEYS:
        mask = final.get(f"_{key}")
        if key in final and (mask is None or mask[k]):
            return bool(final[key][k])
    return None
