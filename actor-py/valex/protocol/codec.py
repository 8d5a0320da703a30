"""The codec: bincode 1.3.3 fixint little-endian after an 8-byte header, and the entry points
``encode``, ``decode``, ``decode_any``, ``peek_header``. Decoding reads the body, refuses trailing
bytes, then runs :mod:`.validation` on what it read. EnvAct and EnvActed take the straight-line
codecs of :mod:`.fastpath` (the same bytes)."""

from __future__ import annotations

import functools
import struct
from collections.abc import Callable
from typing import Any

import numpy as np

from .errors import (
    BadMagic,
    Malformed,
    ShortHeader,
    TooLarge,
    UnknownKind,
    UnsupportedVersion,
    WrongKind,
)
from .fastpath import FAST_DECODE, FAST_ENCODE
from .types import (
    DEFAULT_MAX_PAYLOAD,
    F32,
    F64,
    HEADER_LEN,
    KIND_NAME,
    MAGIC,
    PROTOCOL_VERSION,
    ROLLOUT_ARRAYS,
    U8,
    Activation,
    BoxSpace,
    Control,
    Dense,
    DiscreteSpace,
    Dtype,
    EnvAct,
    EnvActed,
    EnvClose,
    EnvClosed,
    EnvError,
    EnvErrorCode,
    EnvOpen,
    EnvReset,
    EnvResetReply,
    EnvSpec,
    EnvStep,
    EnvStepReply,
    EpisodeStats,
    Evaluate,
    Hello,
    Kind,
    Message,
    Method,
    ObsNorm,
    PolicyParams,
    Reject,
    Resync,
    Rollout,
    RolloutPlan,
    Space,
    Stop,
    Weights,
)
from .validation import VALIDATE, reshape

# ----------------------------------------------------------------------------- writer


@functools.cache
def _struct(fmt: str) -> struct.Struct:
    """Compiled little-endian layouts, made once: a small request decodes in a few dozen reads."""
    return struct.Struct("<" + fmt)


class _Writer:
    """Collects parts and joins them once: one bytes object for ``zenoh.put`` (which copies)."""

    def __init__(self):
        self.parts: list = []

    def raw(self, fmt: str, *v):
        self.parts.append(_struct(fmt).pack(*v))

    def u8(self, v):
        self.raw("B", v)

    def u32(self, v):
        self.raw("I", v)

    def u64(self, v):
        self.raw("Q", v)

    def f32(self, v):
        self.raw("f", v)

    def f64(self, v):
        self.raw("d", v)

    def bool(self, v):
        self.raw("B", 1 if v else 0)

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

    def _bad(self, reason: str) -> Malformed:
        return Malformed(f"malformed {self.kind} body: {reason}")

    def _take(self, n: int) -> memoryview:
        if n > len(self.buf) - self.pos:
            raise self._bad(f"needs {n} more bytes at offset {self.pos}, {len(self.buf) - self.pos} remain")
        v = self.buf[self.pos : self.pos + n]
        self.pos += n
        return v

    def raw(self, fmt: str):
        st = _struct(fmt)
        return st.unpack_from(self._take(st.size))[0]

    def u8(self):
        return self.raw("B")

    def u32(self):
        return self.raw("I")

    def u64(self):
        return self.raw("Q")

    def f32(self):
        return self.raw("f")

    def f64(self):
        return self.raw("d")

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

    def i64(self):
        return self.raw("q")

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
    w.str(m.actor_id)
    w.str(m.env_id)
    w.u32(m.num_envs)
    w.u32(m.obs_dim)
    w.str(m.obs_layout)
    w.u32(m.act_dim)
    w.array(m.act_low, F32)
    w.array(m.act_high, F32)
    w.u64(m.seed)
    w.str(m.host)
    w.u32(m.pid)
    w.str(m.software)


def _r_hello(r: _Reader) -> Hello:
    return Hello(
        actor_id=r.str(),
        env_id=r.str(),
        num_envs=r.u32(),
        obs_dim=r.u32(),
        obs_layout=r.str(),
        act_dim=r.u32(),
        act_low=r.array(F32),
        act_high=r.array(F32),
        seed=r.u64(),
        host=r.str(),
        pid=r.u32(),
        software=r.str(),
    )


def _w_rollout(w: _Writer, m: Rollout):
    w.str(m.actor_id)
    w.u64(m.policy_version)
    w.u64(m.chunk_seq)
    w.u32(m.t)
    w.u32(m.k)
    w.u32(m.obs_dim)
    w.u32(m.act_dim)
    for name, dtype in ROLLOUT_ARRAYS:
        w.array(getattr(m, name), dtype)


def _r_rollout(r: _Reader) -> Rollout:
    head = dict(
        actor_id=r.str(),
        policy_version=r.u64(),
        chunk_seq=r.u64(),
        t=r.u32(),
        k=r.u32(),
        obs_dim=r.u32(),
        act_dim=r.u32(),
    )
    return Rollout(**head, **{name: r.array(dtype) for name, dtype in ROLLOUT_ARRAYS})


def _w_policy(w: _Writer, p: PolicyParams):
    w.u64(len(p.layers))
    for d in p.layers:
        w.u32(d.in_dim)
        w.u32(d.out_dim)
        w.u32(int(d.activation))
        w.array(d.weight, F32)
        w.array(d.bias, F32)
    w.array(p.log_std, F32)


def _r_policy(r: _Reader) -> PolicyParams:
    n = r.u64()
    if n > len(r.buf) - r.pos:  # each layer takes well over one byte
        raise r._bad(f"{n} layers overrun the payload")
    layers = [
        Dense(
            in_dim=r.u32(), out_dim=r.u32(), activation=Activation(r.variant(3)), weight=r.array(F32), bias=r.array(F32)
        )
        for _ in range(n)
    ]
    return PolicyParams(layers=layers, log_std=r.array(F32))


def _w_weights(w: _Writer, m: Weights):
    w.u64(m.version)
    w.u32(int(m.method))
    w.f32(m.lambda_)
    w.u32(m.segment)
    w.u32(m.obs_dim)
    w.u32(m.act_dim)
    w.array(m.act_low, F32)
    w.array(m.act_high, F32)
    n = m.obs_norm
    w.array(n.mean, F32)
    w.array(n.var, F32)
    w.f32(n.eps)
    w.f32(n.clip)
    w.u32(m.plan.steps_per_chunk)
    w.bool(m.plan.sync)
    _w_policy(w, m.exploit)
    w.option(m.explore, lambda p: _w_policy(w, p))


def _r_weights(r: _Reader) -> Weights:
    version = r.u64()
    method = Method(r.variant(3))
    lam, segment = r.f32(), r.u32()
    obs_dim, act_dim = r.u32(), r.u32()
    low, high = r.array(F32), r.array(F32)
    norm = ObsNorm(mean=r.array(F32), var=r.array(F32), eps=r.f32(), clip=r.f32())
    plan = RolloutPlan(steps_per_chunk=r.u32(), sync=r.bool())
    exploit = _r_policy(r)
    explore = r.option(lambda: _r_policy(r))
    return Weights(
        version=version,
        method=method,
        lambda_=lam,
        segment=segment,
        obs_dim=obs_dim,
        act_dim=act_dim,
        act_low=low,
        act_high=high,
        obs_norm=norm,
        plan=plan,
        exploit=exploit,
        explore=explore,
    )


def _w_episode(w: _Writer, m: EpisodeStats):
    w.str(m.actor_id)
    w.u64(m.policy_version)
    w.u32(m.env_index)
    w.f64(m.episode_return)
    w.u32(m.length)
    w.option(m.success, w.bool)
    w.f32(m.exploit_share)
    w.option(m.eval_request, w.u64)


def _r_episode(r: _Reader) -> EpisodeStats:
    return EpisodeStats(
        actor_id=r.str(),
        policy_version=r.u64(),
        env_index=r.u32(),
        episode_return=r.f64(),
        length=r.u32(),
        success=r.option(r.bool),
        exploit_share=r.f32(),
        eval_request=r.option(r.u64),
    )


def _w_control(w: _Writer, m: Control):
    w.option(m.target, w.str)
    c = m.command
    if isinstance(c, Stop):
        w.u32(0)
    elif isinstance(c, Evaluate):
        w.u32(1)
        w.u64(c.request_id)
        w.u32(c.episodes)
        w.u64(c.policy_version)
    elif isinstance(c, Reject):
        w.u32(2)
        w.str(c.reason)
    else:
        w.u32(3)
        w.u64(c.policy_version)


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
        w.u32(0)
        w.u64(len(sp.shape))
        for d in sp.shape:
            w.u32(d)
        w.u32(int(sp.dtype))
        w.array(sp.low, F64)
        w.array(sp.high, F64)
    else:
        w.u32(1)
        w.u64(sp.n)
        w.raw("q", sp.start)


def _r_space(r: _Reader) -> Space:
    if r.variant(2) == 0:
        n = r.u64()
        if n > (len(r.buf) - r.pos) // 4:
            raise r._bad(f"shape of {n} dimensions overruns the payload at offset {r.pos}")
        shape = tuple(r.u32() for _ in range(n))
        return BoxSpace(shape=shape, dtype=Dtype(r.variant(5)), low=r.array(F64), high=r.array(F64))
    return DiscreteSpace(n=r.u64(), start=r.i64())


def _w_env_request(w: _Writer, m):
    w.u32(m.VARIANT)
    if isinstance(m, EnvOpen):
        w.str(m.client)
        w.u32(m.num_envs)
    elif isinstance(m, EnvReset):
        w.u64(m.session)
        w.option(m.seed, w.u64)
        w.array(m.mask, U8)
        w.str(m.options)
    elif isinstance(m, EnvStep):
        w.u64(m.session)
        w.array(m.actions, F64)
    elif isinstance(m, EnvAct):
        w.u64(m.session)
        w.u64(m.seq)
        w.array(m.reset, U8)
        w.bool(m.autoreset)
        w.array(m.actions, F64)
    else:
        w.u64(m.session)


def _r_env_request(r: _Reader):
    v = r.variant(5)
    if v == 0:
        return EnvOpen(client=r.str(), num_envs=r.u32())
    if v == 1:
        return EnvReset(session=r.u64(), seed=r.option(r.u64), mask=r.array(U8), options=r.str())
    if v == 2:
        return EnvStep(session=r.u64(), actions=r.array(F64))
    if v == 4:
        return EnvAct(session=r.u64(), seq=r.u64(), reset=r.array(U8), autoreset=r.bool(), actions=r.array(F64))
    return EnvClose(session=r.u64())


def _w_stepped(w: _Writer, m):
    """A step's outcome: the fields ``EnvStepReply`` and ``EnvActed`` share, in their order."""
    w.u32(m.num_envs)
    w.u32(m.obs_size)
    w.array(m.obs, F64)
    w.array(m.rewards, F64)
    w.array(m.terminated, U8)
    w.array(m.truncated, U8)
    w.strs(m.infos)


def _r_stepped(r: _Reader) -> dict:
    return dict(
        num_envs=r.u32(),
        obs_size=r.u32(),
        obs=r.array(F64),
        rewards=r.array(F64),
        terminated=r.array(U8),
        truncated=r.array(U8),
        infos=r.strs(),
    )


def _w_env_reply(w: _Writer, m):
    w.u32(m.VARIANT)
    if isinstance(m, EnvSpec):
        w.u64(m.session)
        w.str(m.env_id)
        w.u32(m.num_envs)
        _w_space(w, m.observation_space)
        _w_space(w, m.action_space)
        w.option(m.max_episode_steps, w.u32)
        w.str(m.server)
        w.str(m.obs_layout)
    elif isinstance(m, EnvResetReply):
        w.u32(m.num_envs)
        w.u32(m.obs_size)
        w.array(m.obs, F64)
        w.strs(m.infos)
    elif isinstance(m, EnvStepReply):
        _w_stepped(w, m)
    elif isinstance(m, EnvError):
        w.u32(int(m.code))
        w.str(m.message)
    elif isinstance(m, EnvActed):
        w.u64(m.seq)
        _w_stepped(w, m)
        w.array(m.final_obs, F64)


def _r_env_reply(r: _Reader):
    v = r.variant(6)
    if v == 0:
        return EnvSpec(
            session=r.u64(),
            env_id=r.str(),
            num_envs=r.u32(),
            observation_space=_r_space(r),
            action_space=_r_space(r),
            max_episode_steps=r.option(r.u32),
            server=r.str(),
            obs_layout=r.str(),
        )
    if v == 1:
        return EnvResetReply(num_envs=r.u32(), obs_size=r.u32(), obs=r.array(F64), infos=r.strs())
    if v == 2:
        return EnvStepReply(**_r_stepped(r))
    if v == 3:
        return EnvClosed()
    if v == 5:
        seq = r.u64()
        return EnvActed(seq=seq, **_r_stepped(r), final_obs=r.array(F64))
    return EnvError(code=EnvErrorCode(r.variant(6)), message=r.str())


# Per kind, its writer and reader: each writer takes its kind's messages.
_CODECS: dict[Kind, tuple[Callable[[_Writer, Any], None], Callable[[_Reader], Message]]] = {
    Kind.HELLO: (_w_hello, _r_hello),
    Kind.ROLLOUT: (_w_rollout, _r_rollout),
    Kind.WEIGHTS: (_w_weights, _r_weights),
    Kind.EPISODE_STATS: (_w_episode, _r_episode),
    Kind.CONTROL: (_w_control, _r_control),
    Kind.ENV_REQUEST: (_w_env_request, _r_env_request),
    Kind.ENV_REPLY: (_w_env_reply, _r_env_reply),
}


# ----------------------------------------------------------------------------- entry points


def encode(msg: Message) -> bytes:
    """Header + body as one ``bytes``."""
    fast = FAST_ENCODE.get(type(msg))
    return fast(msg) if fast is not None else _encode_generic(msg)


def _encode_generic(msg: Message) -> bytes:
    kind = msg.KIND
    w = _Writer()
    w.parts.append(MAGIC + struct.pack("<HH", PROTOCOL_VERSION, int(kind)))
    _CODECS[kind][0](w, msg)
    return w.bytes()


def peek_header(payload) -> Kind:
    buf = memoryview(payload)
    if len(buf) < HEADER_LEN:
        raise ShortHeader(f"payload of {len(buf)} bytes is shorter than the {HEADER_LEN}-byte header")
    magic = bytes(buf[:4])
    if magic != MAGIC:
        raise BadMagic(f"bad magic {magic.hex()}: not a valex message")
    version, raw = struct.unpack_from("<HH", buf, 4)
    if version != PROTOCOL_VERSION:
        raise UnsupportedVersion(
            f"protocol version {version} is not supported (this side speaks version {PROTOCOL_VERSION})"
        )
    try:
        return Kind(raw)
    except ValueError:
        raise UnknownKind(f"unknown message kind {raw}") from None


def decode_any(payload, limit: int = DEFAULT_MAX_PAYLOAD) -> Message:
    """Decodes whichever message the header announces; raises only :class:`ProtocolError`."""
    buf = memoryview(payload).cast("B")
    n = len(buf)
    if n > limit:
        raise TooLarge(f"payload of {n} bytes exceeds the limit of {limit} bytes")
    fast = FAST_DECODE.get(buf[:12].tobytes())
    if fast is not None:
        msg = fast(buf, n)
        if msg is not None:
            return msg
    return _decode_generic(buf)


def _decode_generic(buf: memoryview) -> Message:
    kind = peek_header(buf)
    r = _Reader(buf[HEADER_LEN:], KIND_NAME[kind])
    msg = _CODECS[kind][1](r)
    r.end()
    VALIDATE[kind](msg)
    return reshape(msg)


def decode(payload, cls, limit: int = DEFAULT_MAX_PAYLOAD):
    """Decodes a message that must be of type ``cls``."""
    if len(memoryview(payload)) > limit:
        raise TooLarge(f"payload of {len(memoryview(payload))} bytes exceeds the limit of {limit} bytes")
    kind = peek_header(payload)
    if kind != cls.KIND:
        raise WrongKind(f"expected a {KIND_NAME[cls.KIND]} message, got {KIND_NAME[kind]}")
    return decode_any(payload, limit)
