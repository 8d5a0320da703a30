"""The message types: field order is wire order and mirrors ``protocol/src/messages.rs``; change
both or neither. Arrays are numpy arrays in their natural shape (time-major ``(T, K, ...)``); on
the wire they are flat, C order, f32 (u8 for flags)."""

from __future__ import annotations

import enum
from dataclasses import dataclass

import numpy as np

MAGIC = b"VALX"
PROTOCOL_VERSION = 3
HEADER_LEN = 8
DEFAULT_MAX_PAYLOAD = 64 << 20

# Wire dtypes: arrays travel flat, little-endian.
F32 = np.dtype("<f4")
F64 = np.dtype("<f8")
U8 = np.dtype("u1")


class Kind(enum.IntEnum):
    HELLO = 1
    ROLLOUT = 2
    WEIGHTS = 3
    EPISODE_STATS = 4
    CONTROL = 5
    ENV_REQUEST = 6
    ENV_REPLY = 7


KIND_NAME = {
    Kind.HELLO: "Hello",
    Kind.ROLLOUT: "Rollout",
    Kind.WEIGHTS: "Weights",
    Kind.EPISODE_STATS: "EpisodeStats",
    Kind.CONTROL: "Control",
    Kind.ENV_REQUEST: "EnvRequest",
    Kind.ENV_REPLY: "EnvReply",
}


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
    obs_layout: str  # where each Dict / Tuple leaf lies in the flat obs (valex.envs.obs_layout); "" for a Box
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


# The Rollout's arrays in wire order, with their dtypes.
ROLLOUT_ARRAYS = [
    ("obs", F32),
    ("actions", F32),
    ("behavior_logp", F32),
    ("selected", U8),
    ("kl", F32),
    ("rewards", F32),
    ("terminated", U8),
    ("truncated", U8),
    ("final_obs", F32),
]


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
    segment: int  # steps a selector choice holds: 1 every step, N, 0 the episode
    obs_dim: int
    act_dim: int
    act_low: np.ndarray
    act_high: np.ndarray
    obs_norm: ObsNorm
    plan: RolloutPlan
    exploit: PolicyParams
    explore: PolicyParams | None
    KIND = Kind.WEIGHTS


@dataclass
class EpisodeStats:
    actor_id: str
    policy_version: int
    env_index: int
    episode_return: float
    length: int
    success: bool | None
    exploit_share: float
    eval_request: int | None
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
    target: str | None
    command: Stop | Evaluate | Reject | Resync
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


Space = BoxSpace | DiscreteSpace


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
    seed: int | None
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
class EnvAct:
    """The fast path's step, published on the session's ``act`` key (``keys.env_session``)."""

    session: int
    seq: int  # echoed by the reply
    reset: np.ndarray  # (K,) u8: reset (unseeded) instead of stepped; empty: step every env
    autoreset: bool  # reset envs that end now, their final observations in the reply's final_obs
    actions: np.ndarray  # (K, action flat size) f64 (flat after decoding)
    KIND = Kind.ENV_REQUEST
    VARIANT = 4


@dataclass
class EnvSpec:
    session: int
    env_id: str
    num_envs: int
    observation_space: Space
    action_space: Space
    max_episode_steps: int | None
    server: str
    # Where each Dict / Tuple leaf lies in the flat observation served (as Hello's obs_layout); "" for a Box
    obs_layout: str = ""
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


@dataclass
class EnvActed:
    """The answer to :class:`EnvAct`; an env reset instead of stepped has reward 0, flags 0."""

    seq: int
    num_envs: int
    obs_size: int
    obs: np.ndarray  # (K, obs_size) f64, after any reset
    rewards: np.ndarray
    terminated: np.ndarray
    truncated: np.ndarray
    infos: list
    final_obs: np.ndarray  # (ended envs, obs_size) f64 with autoreset, else empty
    KIND = Kind.ENV_REPLY
    VARIANT = 5


EnvRequest = EnvOpen | EnvReset | EnvStep | EnvClose | EnvAct
EnvReply = EnvSpec | EnvResetReply | EnvStepReply | EnvClosed | EnvError | EnvActed

Message = Hello | Rollout | Weights | EpisodeStats | Control | EnvRequest | EnvReply
