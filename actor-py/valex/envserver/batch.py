"""The K envs of one session, stepped as one batch (docs/design.md §4 "Environment server").

One request is one pass: the action rows are checked and cast to the space's dtype once for the
whole batch, each env writes its observation into a preallocated ``(K, obs size)`` row, and
finiteness is checked once at the end. ``step_s`` accumulates the time spent inside the envs'
own ``step``/``reset`` calls, so the server can report its overhead beyond them."""

from __future__ import annotations

import json
import math
import time

import gymnasium as gym
import numpy as np

from .. import protocol as p
from ..protocol.fastpath import all_finite
from ..protocol.types import F64, U8
from . import spaces

_INTS = frozenset({np.int8, np.int16, np.int32, np.int64, np.uint8, np.uint16, np.uint32, np.uint64})
_KEYS: dict = {}  # an info key -> its JSON text and ": ", for the keys an env repeats every step
_MAX_KEYS = 4096
_quote = json.encoder.encode_basestring_ascii  # json.dumps's own, with ensure_ascii
_float_repr = float.__repr__  # json.dumps's float text, for np.float64 too (a float subclass)


class EnvFailure(Exception):
    """An env raised or produced a value the wire cannot carry; ``code`` for the error reply."""

    def __init__(self, code: p.EnvErrorCode, message: str, env: int | None = None):
        super().__init__(message)
        self.code, self.env = code, env  # env: the batch's index of the env that failed, if one did


def info_json(info: dict) -> str:
    """:func:`spaces.info_json`'s JSON, written here in one pass when every entry is a finite
    plain or numpy scalar under a str key (each step's case); anything else takes its filtering."""
    if not info:
        return "{}"
    parts = []
    for key, v in info.items():
        t = type(v)
        if t is float or t is np.float64 or t is np.float32 or t is np.float16:
            if not math.isfinite(v):
                return spaces.info_json(info)
            text = _float_repr(float(v))  # float(): item()'s value for float32
        elif t is bool or t is np.bool_:
            text = "true" if v else "false"
        elif t is int or t in _INTS:
            text = int.__repr__(int(v))
        elif t is str or t is np.str_:
            text = _quote(v)
        elif v is None:
            text = "null"
        else:
            return spaces.info_json(info)
        if type(key) is not str:
            return spaces.info_json(info)
        k = _KEYS.get(key)
        if k is None:
            k = _quote(key) + ": "
            if len(_KEYS) < _MAX_KEYS:
                _KEYS[key] = k
        parts.append(k + text)
    return "{" + ", ".join(parts) + "}"


def batch_arrays(buffer, k: int, obs_size: int) -> tuple:
    """A batch's observations ``(k, obs size)`` f64, rewards f64, terminated and truncated u8,
    laid out one after the other in ``buffer`` (None: fresh zeros), in the wire's dtypes."""
    if buffer is None:
        return np.zeros((k, obs_size), F64), np.zeros(k, F64), np.zeros(k, U8), np.zeros(k, U8)
    obs = np.ndarray((k, obs_size), F64, buffer)
    rewards = np.ndarray(k, F64, buffer, offset=obs.nbytes)
    term = np.ndarray(k, U8, buffer, offset=obs.nbytes + rewards.nbytes)
    return obs, rewards, term, np.ndarray(k, U8, buffer, offset=obs.nbytes + rewards.nbytes + k)


def batch_nbytes(k: int, obs_size: int) -> int:
    return k * (8 * obs_size + 8 + 2)


# Values up to which a Python loop is cheaper than numpy's calls (as in protocol/fastpath.py).
_SMALL = 64


class EnvBatch:
    """``envs`` stepped into ``arrays`` (:func:`batch_arrays`; None: its own); ``first``: the
    index of ``envs[0]`` in the session, for messages (a worker's share of a batch)."""

    def __init__(
        self,
        envs: list,
        observation_space: gym.Space,
        action_space: gym.Space,
        *,
        arrays: tuple | None = None,
        first: int = 0,
    ):
        self.envs, self.first = envs, first
        self.k = k = len(envs)
        self.obs_space, self.act_space = observation_space, action_space
        # A Box or a Discrete space, as spaces.to_wire has checked: a Discrete's elements are scalars.
        self.obs_shape = observation_space.shape if isinstance(observation_space, gym.spaces.Box) else ()
        self.obs_size = int(np.prod(self.obs_shape, dtype=np.int64))
        self.act_size = int(np.prod(action_space.shape)) if isinstance(action_space, gym.spaces.Box) else 1
        # Wire dtypes: replies are encoded from these as they are.
        self.obs, self.rewards, self.terminated, self.truncated = arrays or batch_arrays(None, k, self.obs_size)
        self._obs_rows = [self.obs[i].reshape(self.obs_shape) for i in range(k)]  # views, written in place
        self.live = [False] * k  # reset since its episode last ended (a list: K is small, numpy's calls are not)
        self.step_s = 0.0
        self._all = np.arange(k)
        self._obs_flat = self.obs.reshape(-1)  # a view
        self._no_final = self.obs[:0]
        self._float_box, self._act_shape = False, None
        if isinstance(action_space, gym.spaces.Box):
            self._act_shape = (k, *action_space.shape)
            # A float Box's actions are cast, then bounded: the other kinds' values are checked first.
            self._float_box = not np.issubdtype(action_space.dtype, np.integer)
            if self._float_box:
                self._act_low = np.broadcast_to(action_space.low, self._act_shape)
                self._act_high = np.broadcast_to(action_space.high, self._act_shape)
                # Up to _SMALL values Python's comparisons beat numpy's per-call overhead (1.4
                # against 4.9 µs a Hopper step, measured here): the bounds as pairs for that check.
                n = self._act_low.size
                bounds = zip(self._act_low.ravel().tolist(), self._act_high.ravel().tolist(), strict=True)
                self._act_bounds = list(bounds) if n <= _SMALL else None

    def close(self) -> None:
        for env in self.envs:
            env.close()

    # ------------------------------------------------------------------ actions and observations

    def actions(self, flat: np.ndarray) -> np.ndarray:
        """The ``(K, …)`` actions in the space's own dtype, one cast for the batch; a bad request
        names the first env whose row a Discrete or integer Box cannot take."""
        space = self.act_space
        if self._float_box:
            acts = flat.reshape(self._act_shape).astype(space.dtype)
            # An env may index with or integrate any action it is given: one beyond the space (or
            # beyond float32, inf after the cast) is a client's bug, refused before any env steps.
            if not self._actions_in_bounds(acts):
                rows = acts.reshape(self.k, -1)
                low, high = self._act_low.reshape(self.k, -1), self._act_high.reshape(self.k, -1)
                bad = ~(np.isfinite(rows) & (rows >= low) & (rows <= high))
                i, j = (int(x[0]) for x in np.nonzero(bad))
                raise EnvFailure(
                    p.EnvErrorCode.BAD_REQUEST,
                    f"env {self.first + i}: action[{j}] = {rows[i, j]} after the cast to {space.dtype} is outside "
                    f"the action space [{low[i, j]}, {high[i, j]}]: clip actions to the space before sending them",
                )
            return acts
        rows = flat.reshape(self.k, self.act_size)
        if isinstance(space, gym.spaces.Discrete):
            col = rows[:, 0]
            bad = (col != np.floor(col)) | (col < space.start) | (col >= space.start + space.n)
        else:
            info = np.iinfo(space.dtype)  # outside it, the cast would wrap around
            bad = ((rows != np.floor(rows)) | (rows < info.min) | (rows > info.max)).any(axis=1)
        if bad.any():
            i = int(np.flatnonzero(bad)[0])
            try:
                spaces.check_action(space, rows[i], i)  # the message for that kind of space
            except ValueError as e:
                raise EnvFailure(p.EnvErrorCode.BAD_REQUEST, str(e)) from None
        if isinstance(space, gym.spaces.Discrete):
            return rows[:, 0].astype(np.int64)
        return rows.reshape(self._act_shape).astype(space.dtype)

    def _actions_in_bounds(self, acts: np.ndarray) -> bool:
        """Every action finite and inside the space (NaN fails every comparison; inf - inf is NaN)."""
        if self._act_bounds is not None:
            return all(
                lo <= x <= hi and x - x == 0
                for x, (lo, hi) in zip(acts.ravel().tolist(), self._act_bounds, strict=True)
            )
        return bool(np.isfinite(acts).all() and (acts >= self._act_low).all() and (acts <= self._act_high).all())

    def _put_obs(self, i: int, obs) -> None:
        if getattr(obs, "shape", None) == self.obs_shape:
            self._obs_rows[i][...] = obs
            return
        row = spaces.flat_value(obs)  # a list, a scalar, a wrong shape: checked the slow way
        if row.size != self.obs_size:
            raise EnvFailure(
                p.EnvErrorCode.ENV_FAILURE,
                f"env {self.first + i}: observation of {row.size} values (space: {self.obs_size})",
                env=i,
            )
        self.obs[i] = row

    def _check_finite(self, rows: np.ndarray, rewards: bool = True) -> None:
        bad = ~np.isfinite(self.obs[rows]).all(axis=1)
        if rewards:
            bad |= ~np.isfinite(self.rewards[rows])
        if bad.any():
            i = int(rows[np.flatnonzero(bad)[0]])
            for j in rows[bad].tolist():
                self.live[j] = False
            raise EnvFailure(p.EnvErrorCode.ENV_FAILURE, f"env {i}: observation or reward not finite")

    # ------------------------------------------------------------------ the envs' own calls
    # The two methods a batch of worker processes (workers.py) replaces; everything else
    # (checks, liveness, autoreset) is the same for both.

    def _reset_rows(self, rows: list, seeds: list | None, options: dict | None) -> list:
        """Resets env ``rows[j]`` with ``seeds[j]`` (None: no seeds), writing their observations;
        returns their infos' JSON. Raises :class:`EnvFailure` naming the env that failed."""
        infos = []
        clock = time.perf_counter
        for j, i in enumerate(rows):
            t = clock()
            try:
                obs, info = self.envs[i].reset(seed=None if seeds is None else seeds[j], options=options)
            except Exception as e:
                raise EnvFailure(
                    p.EnvErrorCode.ENV_FAILURE, f"env {self.first + i}: reset raised {type(e).__name__}: {e}", env=i
                ) from None
            finally:
                self.step_s += clock() - t
            self._put_obs(i, obs)
            infos.append(info_json(info))
        return infos

    def _step_rows(self, acts: np.ndarray, reset: np.ndarray | None) -> tuple[list, list]:
        """Steps every env not in ``reset``, writing observations, rewards and flags; returns the
        K infos' JSON (``{}`` where the env gave none or was not stepped) and the envs that ended."""
        infos = ["{}"] * self.k
        rewards, term, trunc, rows = self.rewards, self.terminated, self.truncated, self._obs_rows
        ended = []
        clock, step_s = time.perf_counter, 0.0
        for i, env in enumerate(self.envs):
            if reset is not None and reset[i]:
                continue
            t = clock()
            try:
                obs, rewards[i], term[i], trunc[i], info = env.step(acts[i])
            except Exception as e:
                raise EnvFailure(
                    p.EnvErrorCode.ENV_FAILURE, f"env {self.first + i}: step raised {type(e).__name__}: {e}", env=i
                ) from None
            finally:
                step_s += clock() - t
            if getattr(obs, "shape", None) == self.obs_shape:
                rows[i][...] = obs
            else:
                self._put_obs(i, obs)
            if term[i] or trunc[i]:  # as stored: what the reply says
                ended.append(i)
            if info:
                infos[i] = info_json(info)
        self.step_s += step_s
        return infos, ended

    # ------------------------------------------------------------------ reset and step

    def _reset_live(self, rows: list, seeds: list | None, options: dict | None) -> list:
        try:
            infos = self._reset_rows(rows, seeds, options)
        except EnvFailure as e:
            if e.env is not None:  # None: a whole worker (workers.py), which marked its envs
                self.live[e.env] = False
            raise
        for i in rows:
            self.live[i] = True
        return infos

    def reset(self, mask: np.ndarray, seed: int | None, options: dict | None) -> list:
        """Resets the masked envs (env i gets ``seed + i``); returns the K infos (``{}`` for the others)."""
        infos = ["{}"] * self.k
        rows = np.flatnonzero(mask)
        todo = rows.tolist()
        seeds = None if seed is None else [(seed + i) % 2**64 for i in todo]
        for i, info in zip(todo, self._reset_live(todo, seeds, options), strict=True):
            infos[i] = info
        self._check_finite(rows, rewards=False)
        return infos

    def step(self, flat_actions: np.ndarray, reset: np.ndarray | None, autoreset: bool) -> tuple[list, np.ndarray]:
        """Steps every env not in ``reset`` ((K,) bool, or None for none) and resets those instead
        (reward 0, flags 0); with ``autoreset``, also resets the envs that end now. Returns the K
        infos and the final observations of the envs autoreset, ``(ended, obs size)`` (empty
        without ``autoreset``)."""
        acts = self.actions(flat_actions)
        if reset is None:
            if not all(self.live):
                self._not_reset([i for i, up in enumerate(self.live) if not up])
        else:
            waiting = [i for i, (up, r) in enumerate(zip(self.live, reset, strict=True)) if not (up or r)]
            if waiting:
                self._not_reset(waiting)
        try:
            infos, ended = self._step_rows(acts, reset)
        except EnvFailure as e:
            if e.env is not None:  # None: a whole worker (workers.py), which marked its envs
                self.live[e.env] = False
            raise
        rewards, term, trunc = self.rewards, self.terminated, self.truncated
        if reset is None:
            if not (all_finite(self._obs_flat) and all_finite(rewards)):  # one check for the batch
                self._check_finite(self._all)
        else:
            self._check_finite(np.flatnonzero(~reset))
        for i in ended:
            self.live[i] = False
        if reset is not None:
            again = np.flatnonzero(reset)
            for i in again:
                rewards[i], term[i], trunc[i] = 0.0, 0, 0
            for i, info in zip(again.tolist(), self._reset_live(again.tolist(), None, None), strict=True):
                infos[i] = info
            self._check_finite(again, rewards=False)
        if not autoreset or not ended:
            return infos, self._no_final
        final = self.obs[ended]
        self._reset_live(ended, None, None)  # SB3 keeps the final step's info, not the reset's
        self._check_finite(np.asarray(ended), rewards=False)
        return infos, final

    @staticmethod
    def _not_reset(waiting: list):
        raise EnvFailure(p.EnvErrorCode.NOT_RESET, f"envs {waiting} have no episode running: reset them first")
