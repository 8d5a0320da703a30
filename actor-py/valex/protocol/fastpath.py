"""The env server's steps on raw offsets: EnvAct and EnvActed cross the wire once each per step
(docs/design.md §4), so they get straight-line codecs, a few struct calls instead of one reader or
writer call per field. The bytes are the generic codec's (:mod:`.codec`), which dispatches here. A
fast decoder returns None for anything it does not accept as valid, and the generic path then
decodes it again, so errors (and the fuzzer's outcomes) stay the generic ones."""

from __future__ import annotations

import functools
import math
import struct
from collections.abc import Callable
from typing import Any

import numpy as np

from .types import (
    F64,
    MAGIC,
    PROTOCOL_VERSION,
    U8,
    EnvAct,
    EnvActed,
    Kind,
    Message,
)

_U64 = struct.Struct("<Q")
_ACT_HEAD = struct.Struct("<QQQ")  # session, seq, reset's length
_BQ = struct.Struct("<BQ")  # a bool, then the next array's length
_ACTED_HEAD = struct.Struct("<QIIQ")  # seq, num_envs, obs_size, obs's length
_SMALL = 64  # up to this many values, Python's math beats numpy's per-call overhead


_NO_RESET = np.zeros(0, U8)  # an EnvAct's usual reset mask (no env reset), shared
_NO_RESET.flags.writeable = False


def _header(kind: Kind, variant: int) -> bytes:
    return MAGIC + struct.pack("<HHI", PROTOCOL_VERSION, int(kind), variant)


_ACT_PREFIX = _header(Kind.ENV_REQUEST, EnvAct.VARIANT)
_ACTED_PREFIX = _header(Kind.ENV_REPLY, EnvActed.VARIANT)


def all_finite(a: np.ndarray) -> bool:
    if a.size <= _SMALL:
        return all(map(math.isfinite, (a if a.ndim == 1 else a.ravel()).tolist()))
    return bool(np.isfinite(a).all())


def _flags(raw) -> bool:
    """Every byte 0 or 1."""
    return not raw or max(raw) <= 1


# Arrays go to b"".join as they are (C-contiguous buffers): one copy, into the message.


def _e_act(m: EnvAct) -> bytes:
    reset = np.ascontiguousarray(m.reset, dtype=U8)
    actions = np.ascontiguousarray(m.actions, dtype=F64)
    # numpy's stubs give arrays the buffer protocol (__buffer__) only on Python 3.12 and later.
    return b"".join(
        (  # type: ignore[arg-type]
            _ACT_PREFIX,
            _ACT_HEAD.pack(m.session, m.seq, reset.size),
            reset,
            _BQ.pack(1 if m.autoreset else 0, actions.size),
            actions,
        )
    )


def _act_fields(buf, n: int):
    """``(session, seq, reset's length, autoreset, actions)`` of a valid EnvAct, else None."""
    if n < 45:  # the header, the variant, three u64, the bool and the actions' length
        return None
    session, seq, nr = _ACT_HEAD.unpack_from(buf, 12)
    pos = 36 + nr
    if pos + 9 > n:
        return None
    autoreset, na = _BQ.unpack_from(buf, pos)
    pos += 9
    if autoreset > 1 or pos + 8 * na != n or not _flags(buf[36 : 36 + nr]):
        return None
    actions = np.frombuffer(buf, F64, na, pos)
    if not all_finite(actions):
        return None
    return session, seq, nr, autoreset == 1, actions


def act_fields(payload):
    """For the env server's usual step, without the message object: the fields of an EnvAct that
    :func:`decode_any` would accept (``(session, seq, reset's length, autoreset, actions)``), or
    None for anything else (decode that, for its message or its refusal)."""
    if type(payload) is bytes and payload.startswith(_ACT_PREFIX):
        return _act_fields(payload, len(payload))
    return None


def _d_act(buf: memoryview, n: int):
    fields = _act_fields(buf, n)
    if fields is None:
        return None
    session, seq, nr, autoreset, actions = fields
    return EnvAct(session, seq, np.frombuffer(buf, U8, nr, 36) if nr else _NO_RESET, autoreset, actions)


def _e_acted(m: EnvActed) -> bytes:
    return encode_acted(
        m.seq,
        m.num_envs,
        m.obs_size,
        np.ascontiguousarray(m.obs, dtype=F64),
        np.ascontiguousarray(m.rewards, dtype=F64),
        np.ascontiguousarray(m.terminated, dtype=U8),
        np.ascontiguousarray(m.truncated, dtype=U8),
        m.infos,
        np.ascontiguousarray(m.final_obs, dtype=F64),
    )


def encode_acted(seq, num_envs, obs_size, obs, rewards, term, trunc, infos, final) -> bytes:
    """``encode(EnvActed(…))`` of these fields without the message object, for the server's
    steps: the arrays must be C-contiguous already, f64 but for the u8 flags."""
    parts = [
        _ACTED_PREFIX,
        _ACTED_HEAD.pack(seq, num_envs, obs_size, obs.size),
        obs,
        _U64.pack(rewards.size),
        rewards,
        _U64.pack(term.size),
        term,
        _U64.pack(trunc.size),
        trunc,
        _U64.pack(len(infos)),
    ]
    for info in infos:
        b = info.encode("utf-8")
        parts.append(_U64.pack(len(b)))
        parts.append(b)
    parts.append(_U64.pack(final.size))
    parts.append(final)
    return b"".join(parts)


def _d_infos(buf: memoryview, pos: int, n: int, k: int) -> tuple[list, int] | None:
    """An EnvActed's infos at ``pos`` (their count, then K length-prefixed UTF-8 strings) and the
    position after them; None unless there are exactly K, each within the ``n`` bytes."""
    if pos + 8 > n or _U64.unpack_from(buf, pos)[0] != k:
        return None
    pos += 8
    infos = []
    for _ in range(k):
        if pos + 8 > n:
            return None
        end = pos + 8 + _U64.unpack_from(buf, pos)[0]
        if end > n:
            return None
        try:
            infos.append(str(buf[pos + 8 : end], "utf-8"))
        except UnicodeDecodeError:
            return None
        pos = end
    return infos, pos


def _d_acted(buf: memoryview, n: int):
    if n < 36:
        return None
    seq, k, obs_size, n_obs = _ACTED_HEAD.unpack_from(buf, 12)
    pos = 36
    if k == 0 or n_obs != k * obs_size or pos + 8 * n_obs + 8 > n:
        return None
    obs = np.frombuffer(buf, F64, n_obs, pos)
    pos += 8 * n_obs
    arrays = []
    for itemsize in (8, 1, 1):  # rewards, terminated, truncated: K each
        if pos + 8 > n or _U64.unpack_from(buf, pos)[0] != k or pos + 8 + itemsize * k > n:
            return None
        arrays.append(pos + 8)
        pos += 8 + itemsize * k
    got = _d_infos(buf, pos, n, k)
    if got is None:
        return None
    infos, pos = got
    if pos + 8 > n:
        return None
    n_final = _U64.unpack_from(buf, pos)[0]
    pos += 8
    if pos + 8 * n_final != n:
        return None
    r, t, u = arrays
    term, trunc = buf[t : t + k], buf[u : u + k]
    if not (_flags(term) and _flags(trunc)):
        return None
    if n_final == 0:  # the usual step: no env autoreset
        final = _no_final(obs_size)
    elif not obs_size or n_final != obs_size * sum(a | b for a, b in zip(term, trunc, strict=True)):
        return None  # neither empty nor one row per ended env
    else:
        final = np.frombuffer(buf, F64, n_final, pos)
        if not all_finite(final):
            return None
        final = final.reshape(-1, obs_size)
    rewards = np.frombuffer(buf, F64, k, r)
    if not (all_finite(obs) and all_finite(rewards)):
        return None
    return EnvActed(
        seq,
        k,
        obs_size,
        obs.reshape(k, obs_size),
        rewards,
        np.frombuffer(buf, U8, k, t),
        np.frombuffer(buf, U8, k, u),
        infos,
        final,
    )


@functools.lru_cache(maxsize=64)
def _no_final(obs_size: int) -> np.ndarray:
    """An EnvActed's empty ``final_obs``, as the generic decoder shapes it; read-only and shared."""
    a = np.zeros((0, obs_size) if obs_size else (0, 0), F64)
    a.flags.writeable = False
    return a


FAST_ENCODE: dict[type, Callable[[Any], bytes]] = {EnvAct: _e_act, EnvActed: _e_acted}
FAST_DECODE: dict[bytes, Callable[[memoryview, int], Message | None]] = {  # by their first 12 bytes
    _ACT_PREFIX: _d_act,
    _ACTED_PREFIX: _d_acted,
}
