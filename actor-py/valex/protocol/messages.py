"""Message types and their codec: bincode 1.3.3 fixint little-endian, after an 8-byte header.

Field order is wire order and mirrors ``protocol/src/messages.rs``; change both or neither.
Arrays are numpy arrays in their natural shape (time-major ``(T, K, ...)``); on the wire they are
flat, C order, f32 (u8 for flags).
"""

from __future__ import annotations

import enum
import functools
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
_F64 = np.dtype("<f8")
_U8 = np.dtype("u1")


class Kind(enum.IntEnum):
    HELLO = 1
    ROLLOUT = 2
    WEIGHTS = 3
    EPISODE_STATS = 4
    CONTROL = 5
    ENV_REQUEST = 6
    ENV_REPLY = 7


_KIND_NAME = {Kind.HELLO: "Hello", Kind.ROLLOUT: "Rollout", Kind.WEIGHTS: "Weights",
              Kind.EPISODE_STATS: "EpisodeStats", Kind.CONTROL: "Control", Kind.ENV_REQUEST: "EnvRequest",
              Kind.ENV_REPLY: "EnvReply"}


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
class Resync:
    """The learner collects ``policy_version`` and has no chunk of ours for it (see the Rust doc)."""
    policy_version: int


@dataclass
class Control:
    target: Optional[str]
    command: Union[Stop, Evaluate, Reject, Resync]
    KIND = Kind.CONTROL


# ----------------------------------------------------------------------------- environment server
# Requests go in the query payload on `valex/<run>/env/<name>/{spec,reset,step,close}`; each Rust
# enum variant is its own class here, with its variant index as VARIANT.


class Dtype(enum.IntEnum):
    """Element type of a Box space; values travel as f64, which holds each of these exactly."""
    FLOAT32 = 0
    FLOAT64 = 1
    UINT8 = 2
    INT32 = 3
    INT64 = 4


class EnvErrorCode(enum.IntEnum):
    BAD_REQUEST = 0
    TOO_LARGE = 1
    UNKNOWN_SESSION = 2
    NOT_RESET = 3
    SESSION_LIMIT = 4
    ENV_FAILURE = 5


@dataclass
class BoxSpace:
    shape: tuple
    dtype: Dtype
    low: np.ndarray  # flat f64, one per element; ±inf allowed
    high: np.ndarray


@dataclass
class DiscreteSpace:
    n: int
    start: int


Space = Union[BoxSpace, DiscreteSpace]


def space_flat_size(space: Space) -> int:
    return int(np.prod(space.shape, dtype=np.int64)) if isinstance(space, BoxSpace) else 1


@dataclass
class EnvOpen:
    client: str
    num_envs: int  # 0: the server's default
    KIND = Kind.ENV_REQUEST
    VARIANT = 0


@dataclass
class EnvReset:
    session: int
    seed: Optional[int]
    mask: np.ndarray  # (K,) u8, or empty for every env
    options: str  # Gymnasium's options dict as JSON, "" for none
    KIND = Kind.ENV_REQUEST
    VARIANT = 1


@dataclass
class EnvStep:
    session: int
    actions: np.ndarray  # (K, action flat size) f64 (flat after decoding)
    KIND = Kind.ENV_REQUEST
    VARIANT = 2


@dataclass
class EnvClose:
    session: int
    KIND = Kind.ENV_REQUEST
    VARIANT = 3


@dataclass
class EnvSpec:
    session: int
    env_id: str
    num_envs: int
    observation_space: Space
    action_space: Space
    max_episode_steps: Optional[int]
    server: str
    KIND = Kind.ENV_REPLY
    VARIANT = 0


@dataclass
class EnvResetReply:
    num_envs: int
    obs_size: int
    obs: np.ndarray  # (K, obs_size) f64
    infos: list  # K JSON objects
    KIND = Kind.ENV_REPLY
    VARIANT = 1


@dataclass
class EnvStepReply:
    num_envs: int
    obs_size: int
    obs: np.ndarray  # (K, obs_size) f64
    rewards: np.ndarray  # (K,) f64
    terminated: np.ndarray  # (K,) u8
    truncated: np.ndarray  # (K,) u8
    infos: list
    KIND = Kind.ENV_REPLY
    VARIANT = 2


@dataclass
class EnvClosed:
    KIND = Kind.ENV_REPLY
    VARIANT = 3


@dataclass
class EnvError:
    code: EnvErrorCode
    message: str
    KIND = Kind.ENV_REPLY
    VARIANT = 4


EnvRequest = Union[EnvOpen, EnvReset, EnvStep, EnvClose]
EnvReply = Union[EnvSpec, EnvResetReply, EnvStepReply, EnvClosed, EnvError]

Message = Union[Hello, Rollout, Weights, EpisodeStats, Control, EnvRequest, EnvReply]

# ----------------------------------------------------------------------------- writer


@functools.lru_cache(maxsize=None)
def _struct(fmt: str) -> struct.Struct:
    """Compiled little-endian layouts, made once: a small request decodes in a few dozen reads."""
    return struct.Struct("<" + fmt)


class _Writer:
    """Collects parts and joins them once: one bytes object for ``zenoh.put`` (which copies)."""

    def __init__(self):
        self.parts: list = []

    def raw(self, fmt: str, *v):
        self.parts.append(_struct(fmt).pack(*v))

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

    def strs(self, items):
        self.u64(len(items))
        for x in items:
            self.str(x)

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
        st = _struct(fmt)
        return st.unpack_from(self._take(st.size))[0]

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

    def i64(self): return self.raw("q")

    def strs(self):
        n = self.u64()
        if n > (len(self.buf) - self.pos) // 8:  # each string has its 8-byte length
            raise self._bad(f"{n} strings overrun the payload at offset {self.pos}")
        return [self.str() for _ in range(n)]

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
    elif isinstance(c, Reject):
        w.u32(2); w.str(c.reason)
    else:
        w.u32(3); w.u64(c.policy_version)


def _r_control(r: _Reader) -> Control:
    target = r.option(r.str)
    v = r.variant(4)
    if v == 0:
        return Control(target=target, command=Stop())
    if v == 1:
        return Control(target=target, command=Evaluate(request_id=r.u64(), episodes=r.u32(), policy_version=r.u64()))
    if v == 2:
        return Control(target=target, command=Reject(reason=r.str()))
    return Control(target=target, command=Resync(policy_version=r.u64()))


def _w_space(w: _Writer, sp: Space):
    if isinstance(sp, BoxSpace):
        w.u32(0); w.u64(len(sp.shape))
        for d in sp.shape:
            w.u32(d)
        w.u32(int(sp.dtype)); w.array(sp.low, _F64); w.array(sp.high, _F64)
    else:
        w.u32(1); w.u64(sp.n); w.raw("q", sp.start)


def _r_space(r: _Reader) -> Space:
    if r.variant(2) == 0:
        n = r.u64()
        if n > (len(r.buf) - r.pos) // 4:
            raise r._bad(f"shape of {n} dimensions overruns the payload at offset {r.pos}")
        shape = tuple(r.u32() for _ in range(n))
        return BoxSpace(shape=shape, dtype=Dtype(r.variant(5)), low=r.array(_F64), high=r.array(_F64))
    return DiscreteSpace(n=r.u64(), start=r.i64())


def _w_env_request(w: _Writer, m):
    w.u32(m.VARIANT)
    if isinstance(m, EnvOpen):
        w.str(m.client); w.u32(m.num_envs)
    elif isinstance(m, EnvReset):
        w.u64(m.session); w.option(m.seed, w.u64); w.array(m.mask, _U8); w.str(m.options)
    elif isinstance(m, EnvStep):
        w.u64(m.session); w.array(m.actions, _F64)
    else:
        w.u64(m.session)


def _r_env_request(r: _Reader):
    v = r.variant(4)
    if v == 0:
        return EnvOpen(client=r.str(), num_envs=r.u32())
    if v == 1:
        return EnvReset(session=r.u64(), seed=r.option(r.u64), mask=r.array(_U8), options=r.str())
    if v == 2:
        return EnvStep(session=r.u64(), actions=r.array(_F64))
    return EnvClose(session=r.u64())


def _w_env_reply(w: _Writer, m):
    w.u32(m.VARIANT)
    if isinstance(m, EnvSpec):
        w.u64(m.session); w.str(m.env_id); w.u32(m.num_envs)
        _w_space(w, m.observation_space); _w_space(w, m.action_space)
        w.option(m.max_episode_steps, w.u32); w.str(m.server)
    elif isinstance(m, EnvResetReply):
        w.u32(m.num_envs); w.u32(m.obs_size); w.array(m.obs, _F64); w.strs(m.infos)
    elif isinstance(m, EnvStepReply):
        w.u32(m.num_envs); w.u32(m.obs_size); w.array(m.obs, _F64); w.array(m.rewards, _F64)
        w.array(m.terminated, _U8); w.array(m.truncated, _U8); w.strs(m.infos)
    elif isinstance(m, EnvError):
        w.u32(int(m.code)); w.str(m.message)


def _r_env_reply(r: _Reader):
    v = r.variant(5)
    if v == 0:
        return EnvSpec(session=r.u64(), env_id=r.str(), num_envs=r.u32(), observation_space=_r_space(r),
                       action_space=_r_space(r), max_episode_steps=r.option(r.u32), server=r.str())
    if v == 1:
        return EnvResetReply(num_envs=r.u32(), obs_size=r.u32(), obs=r.array(_F64), infos=r.strs())
    if v == 2:
        return EnvStepReply(num_envs=r.u32(), obs_size=r.u32(), obs=r.array(_F64), rewards=r.array(_F64),
                            terminated=r.array(_U8), truncated=r.array(_U8), infos=r.strs())
    if v == 3:
        return EnvClosed()
    return EnvError(code=EnvErrorCode(r.variant(6)), message=r.str())


_CODECS = {
    Kind.HELLO: (_w_hello, _r_hello),
    Kind.ROLLOUT: (_w_rollout, _r_rollout),
    Kind.WEIGHTS: (_w_weights, _r_weights),
    Kind.EPISODE_STATS: (_w_episode, _r_episode),
    Kind.CONTROL: (_w_control, _r_control),
    Kind.ENV_REQUEST: (_w_env_request, _r_env_request),
    Kind.ENV_REPLY: (_w_env_reply, _r_env_reply),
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


MAX_SPACE_SIZE = 1 << 24  # as protocol/src/validate.rs


def _v_space(field, sp: Space):
    if isinstance(sp, BoxSpace):
        zero = [i for i, d in enumerate(sp.shape) if d == 0]
        if zero:
            raise ProtocolError("invalid", f"{field}: Box dimension {zero[0]} is 0")
        size = 1
        for d in sp.shape:
            size *= d
        if size > MAX_SPACE_SIZE:
            raise ProtocolError("invalid", f"{field}: Box of {size} elements exceeds {MAX_SPACE_SIZE}")
        _shape("space.low", sp.low, size); _shape("space.high", sp.high, size)
        for name, v in (("space.low", sp.low), ("space.high", sp.high)):
            nan = np.flatnonzero(np.isnan(v))
            if nan.size:
                raise ProtocolError("non_finite", f"{name}[{int(nan[0])}] is not finite")
        bad = np.flatnonzero(np.asarray(sp.low) > np.asarray(sp.high))
        if bad.size:
            i = int(bad[0])
            raise ProtocolError("invalid", f"{field}: low[{i}] = {sp.low[i]} exceeds high[{i}] = {sp.high[i]}")
    elif sp.n == 0:
        raise ProtocolError("invalid", f"{field}: Discrete space of 0 values")


def _v_env_request(m):
    if isinstance(m, EnvReset):
        _flags("mask", m.mask)
    elif isinstance(m, EnvStep):
        _finite("actions", m.actions)


def _v_observed(m):
    _positive("num_envs", m.num_envs)
    _shape("obs", m.obs, m.num_envs * m.obs_size)
    if len(m.infos) != m.num_envs:
        raise ProtocolError("shape", f"infos: expected {m.num_envs} elements, got {len(m.infos)}")
    _finite("obs", m.obs)


def _v_env_reply(m):
    if isinstance(m, EnvSpec):
        _positive("num_envs", m.num_envs)
        _v_space("observation_space", m.observation_space); _v_space("action_space", m.action_space)
    elif isinstance(m, EnvResetReply):
        _v_observed(m)
    elif isinstance(m, EnvStepReply):
        _v_observed(m)
        for f in ("rewards", "terminated", "truncated"):
            _shape(f, getattr(m, f), m.num_envs)
        _flags("terminated", m.terminated); _flags("truncated", m.truncated)
        _finite("rewards", m.rewards)


_VALIDATE = {Kind.HELLO: _v_hello, Kind.ROLLOUT: _v_rollout, Kind.WEIGHTS: _v_weights,
             Kind.EPISODE_STATS: _v_episode, Kind.CONTROL: _v_control, Kind.ENV_REQUEST: _v_env_request,
             Kind.ENV_REPLY: _v_env_reply}


def _reshape(m):
    """Gives decoded flat arrays their natural shapes (views; validation has checked the sizes)."""
    if isinstance(m, Rollout):
        t, k, d, a = m.t, m.k, m.obs_dim, m.act_dim
        m.obs = m.obs.reshape(t + 1, k, d)
        m.actions = m.actions.reshape(t, k, a)
        for f in ("behavior_logp", "selected", "kl", "rewards", "terminated", "truncated"):
            setattr(m, f, getattr(m, f).reshape(t, k))
        m.final_obs = m.final_obs.reshape(-1, d)
    elif isinstance(m, (EnvResetReply, EnvStepReply)):
        m.obs = m.obs.reshape(m.num_envs, m.obs_size)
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
