"""Message types and their codec: bincode 1.3.3 fixint little-endian, after an 8-byte header.

Field order is wire order and mirrors ``protocol/src/messages.rs``; change both or neither.
Arrays are numpy arrays in their natural shape (time-major ``(T, K, ...)``); on the wire they are
flat, C order, f32 (u8 for flags).
"""

from __future__ import annotations

import enum
import struct
from dataclasses import dataclass
from typing import Optional, Union

import numpy as np

from .errors import ProtocolError

MAGIC = b"VALX"
PROTOCOL_VERSION = 1
HEADER_LEN = 8
DEFAULT_MAX_PAYLOAD = 64 << 20

_F32 = np.dtype("<f4")
_U8 = np.dtype("u1")


class Kind(enum.IntEnum):
    HELLO = 1
    ROLLOUT = 2
    WEIGHTS = 3
    EPISODE_STATS = 4
    CONTROL = 5


_KIND_NAME = {Kind.HELLO: "Hello", Kind.ROLLOUT: "Rollout", Kind.WEIGHTS: "Weights",
              Kind.EPISODE_STATS: "EpisodeStats", Kind.CONTROL: "Control"}


class Method(enum.IntEnum):
    M1 = 0
    M2 = 1
    M3 = 2


class Activation(enum.IntEnum):
    IDENTITY = 0
    TANH = 1
    RELU = 2


# ----------------------------------------------------------------------------- messages


@dataclass
class Hello:
    actor_id: str
    env_id: str
    num_envs: int
    obs_dim: int
    act_dim: int
    act_low: np.ndarray  # (act_dim,)
    act_high: np.ndarray  # (act_dim,)
    seed: int
    host: str
    pid: int
    software: str
    KIND = Kind.HELLO


@dataclass
class Rollout:
    actor_id: str
    policy_version: int
    chunk_seq: int
    t: int
    k: int
    obs_dim: int
    act_dim: int
    obs: np.ndarray  # (T+1, K, D) raw
    actions: np.ndarray  # (T, K, A) as sampled, before clipping
    behavior_logp: np.ndarray  # (T, K)
    selected: np.ndarray  # (T, K) u8: 0 = exploit, 1 = explore
    kl: np.ndarray  # (T, K)
    rewards: np.ndarray  # (T, K)
    terminated: np.ndarray  # (T, K) u8
    truncated: np.ndarray  # (T, K) u8
    final_obs: np.ndarray  # (n_done, D), (t, k) order of the steps that ended an episode
    KIND = Kind.ROLLOUT


@dataclass
class Dense:
    in_dim: int
    out_dim: int
    activation: Activation
    weight: np.ndarray  # (out_dim, in_dim)
    bias: np.ndarray  # (out_dim,)


@dataclass
class PolicyParams:
    layers: list
    log_std: np.ndarray  # (act_dim,)


@dataclass
class ObsNorm:
    mean: np.ndarray
    var: np.ndarray
    eps: float
    clip: float


@dataclass
class RolloutPlan:
    steps_per_chunk: int
    sync: bool


@dataclass
class Weights:
    version: int
    method: Method
    lambda_: float  # `lambda` on the Rust side
    obs_dim: int
    act_dim: int
    act_low: np.ndarray
    act_high: np.ndarray
    obs_norm: ObsNorm
    plan: RolloutPlan
    exploit: PolicyParams
    explore: Optional[PolicyParams]
    KIND = Kind.WEIGHTS


@dataclass
class EpisodeStats:
    actor_id: str
    policy_version: int
    env_index: int
    episode_return: float
    length: int
    success: Optional[bool]
    exploit_share: float
    eval_request: Optional[int]
    KIND = Kind.EPISODE_STATS


@dataclass
class Stop:
    pass


@dataclass
class Evaluate:
    request_id: int
    episodes: int
    policy_version: int


@dataclass
class Reject:
    reason: str


@dataclass
class Control:
    target: Optional[str]
    command: Union[Stop, Evaluate, Reject]
    KIND = Kind.CONTROL


Message = Union[Hello, Rollout, Weights, EpisodeStats, Control]

# ----------------------------------------------------------------------------- writer


class _Writer:
    """Collects parts and joins them once: one bytes object for ``zenoh.put`` (which copies)."""

    def __init__(self):
        self.parts: list = []

    def raw(self, fmt: str, *v):
        self.parts.append(struct.pack("<" + fmt, *v))

    def u8(self, v): self.raw("B", v)
    def u32(self, v): self.raw("I", v)
    def u64(self, v): self.raw("Q", v)
    def f32(self, v): self.raw("f", v)
    def f64(self, v): self.raw("d", v)
    def bool(self, v): self.raw("B", 1 if v else 0)

    def str(self, s: str):
        b = s.encode("utf-8")
        self.u64(len(b))
        self.parts.append(b)

    def array(self, a, dtype):
        a = np.ascontiguousarray(a, dtype=dtype).reshape(-1)  # flat: a (0, D) view cannot be cast
        self.u64(a.size)
        self.parts.append(memoryview(a).cast("B"))

    def option(self, v, write):
        if v is None:
            self.u8(0)
        else:
            self.u8(1)
            write(v)

    def bytes(self) -> bytes:
        return b"".join(self.parts)


# ----------------------------------------------------------------------------- reader


class _Reader:
    def __init__(self, buf: memoryview, kind: str):
        self.buf = buf
        self.pos = 0
        self.kind = kind

    def _bad(self, reason: str) -> ProtocolError:
        return ProtocolError("malformed", f"malformed {self.kind} body: {reason}")

    def _take(self, n: int) -> memoryview:
        if n > len(self.buf) - self.pos:
            raise self._bad(f"needs {n} more bytes at offset {self.pos}, {len(self.buf) - self.pos} remain")
        v = self.buf[self.pos:self.pos + n]
        self.pos += n
        return v

    def raw(self, fmt: str):
        return struct.unpack_from("<" + fmt, self._take(struct.calcsize("<" + fmt)))[0]

    def u8(self): return self.raw("B")
    def u32(self): return self.raw("I")
    def u64(self): return self.raw("Q")
    def f32(self): return self.raw("f")
    def f64(self): return self.raw("d")

    def bool(self):
        v = self.u8()
        if v > 1:
            raise self._bad(f"invalid value {v} for bool")
        return v == 1

    def str(self):
        raw = bytes(self._take(self.u64()))
        try:
            return raw.decode("utf-8")
        except UnicodeDecodeError as e:
            raise self._bad(f"invalid utf-8: {e}") from None

    def array(self, dtype):
        n = self.u64()
        if n > (len(self.buf) - self.pos) // dtype.itemsize:
            raise self._bad(f"array of {n} elements overruns the payload at offset {self.pos}")
        # A view, not a copy: decoded arrays share the received buffer (read-only for bytes).
        return np.frombuffer(self._take(n * dtype.itemsize), dtype=dtype)

    def option(self, read):
        tag = self.u8()
        if tag == 0:
            return None
        if tag == 1:
            return read()
        raise self._bad(f"invalid Option tag {tag}")

    def variant(self, names: int) -> int:
        v = self.u32()
        if v >= names:
            raise self._bad(f"enum variant index {v} out of range 0..{names}")
        return v

    def end(self):
        if self.pos != len(self.buf):
            raise self._bad(f"{len(self.buf) - self.pos} trailing bytes")


# ----------------------------------------------------------------------------- bodies


def _w_hello(w: _Writer, m: Hello):
    w.str(m.actor_id); w.str(m.env_id); w.u32(m.num_envs); w.u32(m.obs_dim); w.u32(m.act_dim)
    w.array(m.act_low, _F32); w.array(m.act_high, _F32); w.u64(m.seed); w.str(m.host); w.u32(m.pid)
    w.str(m.software)


def _r_hello(r: _Reader) -> Hello:
    return Hello(actor_id=r.str(), env_id=r.str(), num_envs=r.u32(), obs_dim=r.u32(), act_dim=r.u32(),
                 act_low=r.array(_F32), act_high=r.array(_F32), seed=r.u64(), host=r.str(), pid=r.u32(),
                 software=r.str())


_ROLLOUT_ARRAYS = [("obs", _F32), ("actions", _F32), ("behavior_logp", _F32), ("selected", _U8),
                   ("kl", _F32), ("rewards", _F32), ("terminated", _U8), ("truncated", _U8),
                   ("final_obs", _F32)]


def _w_rollout(w: _Writer, m: Rollout):
    w.str(m.actor_id); w.u64(m.policy_version); w.u64(m.chunk_seq)
    w.u32(m.t); w.u32(m.k); w.u32(m.obs_dim); w.u32(m.act_dim)
    for name, dtype in _ROLLOUT_ARRAYS:
        w.array(getattr(m, name), dtype)


def _r_rollout(r: _Reader) -> Rollout:
    head = dict(actor_id=r.str(), policy_version=r.u64(), chunk_seq=r.u64(), t=r.u32(), k=r.u32(),
                obs_dim=r.u32(), act_dim=r.u32())
    return Rollout(**head, **{name: r.array(dtype) for name, dtype in _ROLLOUT_ARRAYS})


def _w_policy(w: _Writer, p: PolicyParams):
    w.u64(len(p.layers))
    for d in p.layers:
        w.u32(d.in_dim); w.u32(d.out_dim); w.u32(int(d.activation))
        w.array(d.weight, _F32); w.array(d.bias, _F32)
    w.array(p.log_std, _F32)


def _r_policy(r: _Reader) -> PolicyParams:
    n = r.u64()
    if n > len(r.buf) - r.pos:  # each layer takes well over one byte
        raise r._bad(f"{n} layers overrun the payload")
    layers = [Dense(in_dim=r.u32(), out_dim=r.u32(), activation=Activation(r.variant(3)),
                    weight=r.array(_F32), bias=r.array(_F32)) for _ in range(n)]
    return PolicyParams(layers=layers, log_std=r.array(_F32))


def _w_weights(w: _Writer, m: Weights):
    w.u64(m.version); w.u32(int(m.method)); w.f32(m.lambda_); w.u32(m.obs_dim); w.u32(m.act_dim)
    w.array(m.act_low, _F32); w.array(m.act_high, _F32)
    n = m.obs_norm
    w.array(n.mean, _F32); w.array(n.var, _F32); w.f32(n.eps); w.f32(n.clip)
    w.u32(m.plan.steps_per_chunk); w.bool(m.plan.sync)
    _w_policy(w, m.exploit)
    w.option(m.explore, lambda p: _w_policy(w, p))


def _r_weights(r: _Reader) -> Weights:
    version = r.u64()
    method = Method(r.variant(3))
    lam = r.f32()
    obs_dim, act_dim = r.u32(), r.u32()
    low, high = r.array(_F32), r.array(_F32)
    norm = ObsNorm(mean=r.array(_F32), var=r.array(_F32), eps=r.f32(), clip=r.f32())
    plan = RolloutPlan(steps_per_chunk=r.u32(), sync=r.bool())
    exploit = _r_policy(r)
    explore = r.option(lambda: _r_policy(r))
    return Weights(version=version, method=method, lambda_=lam, obs_dim=obs_dim, act_dim=act_dim,
                   act_low=low, act_high=high, obs_norm=norm, plan=plan, exploit=exploit, explore=explore)


def _w_episode(w: _Writer, m: EpisodeStats):
    w.str(m.actor_id); w.u64(m.policy_version); w.u32(m.env_index); w.f64(m.episode_return)
    w.u32(m.length); w.option(m.success, w.bool); w.f32(m.exploit_share); w.option(m.eval_request, w.u64)


def _r_episode(r: _Reader) -> EpisodeStats:
    return EpisodeStats(actor_id=r.str(), policy_version=r.u64(), env_index=r.u32(),
                        episode_return=r.f64(), length=r.u32(), success=r.option(r.bool),
                        exploit_share=r.f32(), eval_request=r.option(r.u64))


def _w_control(w: _Writer, m: Control):
    w.option(m.target, w.str)
    c = m.command
    if isinstance(c, Stop):
        w.u32(0)
    elif isinstance(c, Evaluate):
        w.u32(1); w.u64(c.request_id); w.u32(c.episodes); w.u64(c.policy_version)
    else:
        w.u32(2); w.str(c.reason)


def _r_control(r: _Reader) -> Control:
    target = r.option(r.str)
    v = r.variant(3)
    if v == 0:
        return Control(target=target, command=Stop())
    if v == 1:
        return Control(target=target, command=Evaluate(request_id=r.u64(), episodes=r.u32(), policy_version=r.u64()))
    return Control(target=target, command=Reject(reason=r.str()))


_CODECS = {
    Kind.HELLO: (_w_hello, _r_hello),
    Kind.ROLLOUT: (_w_rollout, _r_rollout),
    Kind.WEIGHTS: (_w_weights, _r_weights),
    Kind.EPISODE_STATS: (_w_episode, _r_episode),
    Kind.CONTROL: (_w_control, _r_control),
}

# ----------------------------------------------------------------------------- validation
# Same checks in the same order as protocol/src/validate.rs, on the flat wire arrays.


def _shape(field, a, expected):
    if a.size != expected:
        raise ProtocolError("shape", f"{field}: expected {expected} elements, got {a.size}")


def _finite(field, a):
    a = np.asarray(a, dtype=np.float64 if isinstance(a, float) else None)
    ok = np.isfinite(a)
    if not ok.all():
        raise ProtocolError("non_finite", f"{field}[{int(np.argmin(ok.ravel()))}] is not finite")


def _flags(field, a):
    bad = np.flatnonzero(np.asarray(a) > 1)
    if bad.size:
        i = int(bad[0])
        raise ProtocolError("invalid", f"{field}: element {i} is {int(a.ravel()[i])}, not 0 or 1")


def _positive(field, x):
    if x == 0:
        raise ProtocolError("invalid", f"{field}: must be at least 1")


def _bounds(act_dim, low, high):
    _shape("act_low", low, act_dim); _shape("act_high", high, act_dim)
    _finite("act_low", low); _finite("act_high", high)
    bad = np.flatnonzero(np.asarray(low) > np.asarray(high))
    if bad.size:
        i = int(bad[0])
        raise ProtocolError("invalid", f"act_low: act_low[{i}] = {low[i]} exceeds act_high[{i}] = {high[i]}")


def _v_hello(m: Hello):
    _positive("num_envs", m.num_envs); _positive("obs_dim", m.obs_dim); _positive("act_dim", m.act_dim)
    _bounds(m.act_dim, m.act_low, m.act_high)


def _v_rollout(m: Rollout):
    for f in ("t", "k", "obs_dim", "act_dim"):
        _positive(f, getattr(m, f))
    steps = m.t * m.k
    _shape("obs", m.obs, (m.t + 1) * m.k * m.obs_dim)
    _shape("actions", m.actions, steps * m.act_dim)
    for f in ("behavior_logp", "selected", "kl", "rewards", "terminated", "truncated"):
        _shape(f, getattr(m, f), steps)
    for f in ("selected", "terminated", "truncated"):
        _flags(f, getattr(m, f))
    done = int(np.count_nonzero(np.asarray(m.terminated) | np.asarray(m.truncated)))
    _shape("final_obs", m.final_obs, done * m.obs_dim)
    for f in ("obs", "actions", "behavior_logp", "kl", "rewards", "final_obs"):
        _finite(f, getattr(m, f))


def _v_policy(field, p: PolicyParams, obs_dim, act_dim):
    if not p.layers:
        raise ProtocolError("invalid", f"{field}: no layers")
    width = obs_dim
    for i, d in enumerate(p.layers):
        _positive("layers.in_dim", d.in_dim); _positive("layers.out_dim", d.out_dim)
        _shape("layers.weight", d.weight, d.out_dim * d.in_dim); _shape("layers.bias", d.bias, d.out_dim)
        _finite("layers.weight", d.weight); _finite("layers.bias", d.bias)
        if d.in_dim != width:
            raise ProtocolError("invalid", f"{field}: layer {i} takes {d.in_dim} inputs but receives {width}")
        width = d.out_dim
    if width != act_dim:
        raise ProtocolError("invalid", f"{field}: outputs {width} values, act_dim is {act_dim}")
    _shape("log_std", p.log_std, act_dim); _finite("log_std", p.log_std)


def _v_weights(m: Weights):
    _positive("obs_dim", m.obs_dim); _positive("act_dim", m.act_dim)
    _finite("lambda", m.lambda_)
    _bounds(m.act_dim, m.act_low, m.act_high)
    n = m.obs_norm
    _shape("obs_norm.mean", n.mean, m.obs_dim); _shape("obs_norm.var", n.var, m.obs_dim)
    _finite("obs_norm.mean", n.mean); _finite("obs_norm.var", n.var)
    neg = np.flatnonzero(np.asarray(n.var) < 0)
    if neg.size:
        raise ProtocolError("invalid", f"obs_norm.var: element {int(neg[0])} is negative")
    for f in ("eps", "clip"):
        v = getattr(n, f)
        if not (np.isfinite(v) and v > 0):
            raise ProtocolError("invalid", f"obs_norm.{f}: {v} is not a positive number")
    _positive("plan.steps_per_chunk", m.plan.steps_per_chunk)
    _v_policy("exploit", m.exploit, m.obs_dim, m.act_dim)
    if m.explore is not None:
        _v_policy("explore", m.explore, m.obs_dim, m.act_dim)
    elif m.method != Method.M1:
        raise ProtocolError("invalid", f"explore: {m.method.name} needs an exploration policy")


def _v_episode(m: EpisodeStats):
    _finite("episode_return", m.episode_return)
    _finite("exploit_share", m.exploit_share)
    if not 0.0 <= m.exploit_share <= 1.0:
        raise ProtocolError("invalid", f"exploit_share: {m.exploit_share} is outside [0, 1]")


def _v_control(m: Control):
    if isinstance(m.command, Evaluate):
        _positive("episodes", m.command.episodes)


_VALIDATE = {Kind.HELLO: _v_hello, Kind.ROLLOUT: _v_rollout, Kind.WEIGHTS: _v_weights,
             Kind.EPISODE_STATS: _v_episode, Kind.CONTROL: _v_control}


def _reshape(m):
    """Gives decoded flat arrays their natural shapes (views; validation has checked the sizes)."""
    if isinstance(m, Rollout):
        t, k, d, a = m.t, m.k, m.obs_dim, m.act_dim
        m.obs = m.obs.reshape(t + 1, k, d)
        m.actions = m.actions.reshape(t, k, a)
        for f in ("behavior_logp", "selected", "kl", "rewards", "terminated", "truncated"):
            setattr(m, f, getattr(m, f).reshape(t, k))
        m.final_obs = m.final_obs.reshape(-1, d)
    elif isinstance(m, Weights):
        for p in filter(None, (m.exploit, m.explore)):
            for layer in p.layers:
                layer.weight = layer.weight.reshape(layer.out_dim, layer.in_dim)
    return m


# ----------------------------------------------------------------------------- entry points


def encode(msg: Message) -> bytes:
    """Header + body as one ``bytes``."""
    kind = msg.KIND
    w = _Writer()
    w.parts.append(MAGIC + struct.pack("<HH", PROTOCOL_VERSION, int(kind)))
    _CODECS[kind][0](w, msg)
    return w.bytes()


def peek_header(payload) -> Kind:
    buf = memoryview(payload)
    if len(buf) < HEADER_LEN:
        raise ProtocolError("short_header", f"payload of {len(buf)} bytes is shorter than the {HEADER_LEN}-byte header")
    magic = bytes(buf[:4])
    if magic != MAGIC:
        raise ProtocolError("bad_magic", f"bad magic {magic.hex()}: not a valex message")
    version, raw = struct.unpack_from("<HH", buf, 4)
    if version != PROTOCOL_VERSION:
        raise ProtocolError("unsupported_version",
                            f"protocol version {version} is not supported (this side speaks version {PROTOCOL_VERSION})")
    try:
        return Kind(raw)
    except ValueError:
        raise ProtocolError("unknown_kind", f"unknown message kind {raw}") from None


def decode_any(payload, limit: int = DEFAULT_MAX_PAYLOAD) -> Message:
    """Decodes whichever message the header announces; raises only :class:`ProtocolError`."""
    buf = memoryview(payload).cast("B")
    if len(buf) > limit:
        raise ProtocolError("too_large", f"payload of {len(buf)} bytes exceeds the limit of {limit} bytes")
    kind = peek_header(buf)
    r = _Reader(buf[HEADER_LEN:], _KIND_NAME[kind])
    msg = _CODECS[kind][1](r)
    r.end()
    _VALIDATE[kind](msg)
    return _reshape(msg)


def decode(payload, cls, limit: int = DEFAULT_MAX_PAYLOAD):
    """Decodes a message that must be of type ``cls``."""
    if len(memoryview(payload)) > limit:
        raise ProtocolError("too_large", f"payload of {len(memoryview(payload))} bytes exceeds the limit of {limit} bytes")
    kind = peek_header(payload)
    if kind != cls.KIND:
        raise ProtocolError("wrong_kind", f"expected a {_KIND_NAME[cls.KIND]} message, got {_KIND_NAME[kind]}")
    return decode_any(payload, limit)


def validate(msg: Message) -> None:
    """Runs the receiver's checks on a message about to be sent (tests, debugging)."""
    _VALIDATE[msg.KIND](msg)
