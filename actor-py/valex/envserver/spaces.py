"""Gymnasium spaces, values and info dicts as the environment-server messages carry them
(docs/design.md §4 "Environment server"): Box and Discrete spaces; every value as f64, which holds
float32, uint8 and int32 values exactly; info dicts cut to their JSON scalar entries."""

from __future__ import annotations

import json
import math

import gymnasium as gym
import numpy as np

from .. import protocol as p

_DTYPES: dict[np.dtype, p.Dtype] = {
    np.dtype(np.float32): p.Dtype.FLOAT32,
    np.dtype(np.float64): p.Dtype.FLOAT64,
    np.dtype(np.uint8): p.Dtype.UINT8,
    np.dtype(np.int32): p.Dtype.INT32,
    np.dtype(np.int64): p.Dtype.INT64,
}
_NUMPY = {v: k for k, v in _DTYPES.items()}


def to_wire(space: gym.Space, what: str) -> p.Space:
    """The message form of a Gymnasium space; ``ValueError`` for the kinds the server does not serve."""
    if isinstance(space, gym.spaces.Box):
        if space.dtype not in _DTYPES:
            raise ValueError(
                f"{what} {space} has dtype {space.dtype}; served Box dtypes: {', '.join(str(d) for d in _DTYPES)}"
            )
        return p.BoxSpace(
            tuple(int(d) for d in space.shape),
            _DTYPES[space.dtype],
            np.asarray(space.low, np.float64).ravel(),
            np.asarray(space.high, np.float64).ravel(),
        )
    if isinstance(space, gym.spaces.Discrete):
        return p.DiscreteSpace(int(space.n), int(space.start))
    raise ValueError(f"{what} {space} is neither a Box nor a Discrete space: the env server serves those two")


def from_wire(space: p.Space) -> gym.Space:
    """The Gymnasium space a message describes (the server's own, bounds and dtype bit for bit)."""
    if isinstance(space, p.BoxSpace):
        dtype = _NUMPY[space.dtype]
        return gym.spaces.Box(
            np.asarray(space.low).reshape(space.shape).astype(dtype),
            np.asarray(space.high).reshape(space.shape).astype(dtype),
            space.shape,
            dtype,
        )
    return gym.spaces.Discrete(space.n, start=space.start)


def flat_value(value) -> np.ndarray:
    """One element of a space as its f64 wire row."""
    return np.asarray(value, np.float64).reshape(-1)


def value_of(space: gym.Space, row: np.ndarray):
    """The element of ``space`` a wire row holds: an array of the space's shape and dtype, or a
    Discrete space's integer (as numpy int64, what Gymnasium's Discrete samples)."""
    if isinstance(space, gym.spaces.Discrete):
        return np.int64(row[0])
    return np.asarray(row).reshape(space.shape).astype(space.dtype)


def check_action(space: gym.Space, row: np.ndarray, env_index: int) -> None:
    """Raises ``ValueError`` for an action row a Discrete or integer Box cannot take (NaN and the
    row length are checked before this)."""
    if isinstance(space, gym.spaces.Discrete):
        a = row[0]
        if a != math.floor(a) or not space.start <= a < space.start + space.n:
            raise ValueError(
                f"env {env_index}: action {a} is not an integer in [{space.start}, {space.start + space.n})"
            )
    elif np.issubdtype(space.dtype, np.integer):
        info = np.iinfo(space.dtype)  # outside it, the cast to the space's dtype would wrap around
        if np.any(row != np.floor(row)) or np.any(row < info.min) or np.any(row > info.max):
            raise ValueError(f"env {env_index}: {space.dtype} actions must be integers in [{info.min}, {info.max}]")


def info_json(info: dict) -> str:
    """The JSON scalar entries of an info dict (bool, int, float, str, None and numpy scalars);
    arrays, nested dicts and non-finite floats are left out."""
    out = {}
    for key, v in info.items():
        if isinstance(v, np.generic):
            v = v.item()
        if v is None or isinstance(v, (bool, int, str)) or (isinstance(v, float) and math.isfinite(v)):
            out[str(key)] = v
    return json.dumps(out)
