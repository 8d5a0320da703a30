"""Python mirror of the valex wire protocol (``protocol/`` crate in Rust; bytes in protocol/README.md).

Types (``types``), codec (``codec``) and the receiver's checks (``validation``) are separate
modules. Decoding checks the size limit, the header, the body, that no bytes trail, then every
length against its shape fields and every float for finiteness, and raises only
:class:`ProtocolError`, as the named subclass of the reason (``errors``).
Decoded arrays are read-only ``numpy.frombuffer`` views on the received bytes (no copy).
"""

from .codec import decode, decode_any, encode, peek_header
from .errors import (
    BadMagic,
    Invalid,
    Malformed,
    NonFinite,
    ProtocolError,
    ShapeMismatch,
    ShortHeader,
    TooLarge,
    UnknownKind,
    UnsupportedVersion,
    WrongKind,
)
from .types import (
    DEFAULT_MAX_PAYLOAD,
    HEADER_LEN,
    MAGIC,
    PROTOCOL_VERSION,
    Activation,
    Control,
    BoxSpace,
    Dense,
    DiscreteSpace,
    Dtype,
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
    Method,
    ObsNorm,
    PolicyParams,
    Reject,
    Resync,
    Rollout,
    RolloutPlan,
    Stop,
    Weights,
    space_flat_size,
)
from .validation import validate

__all__ = [
    "DEFAULT_MAX_PAYLOAD", "HEADER_LEN", "MAGIC", "PROTOCOL_VERSION", "Activation", "Control",
    "Dense", "EpisodeStats", "Evaluate", "Hello", "Kind", "Method", "ObsNorm", "PolicyParams", "Reject",
    "Resync", "ProtocolError", "Rollout", "RolloutPlan", "Stop", "Weights", "decode", "decode_any", "encode",
    "peek_header", "BoxSpace", "DiscreteSpace", "Dtype", "EnvClose", "EnvClosed", "EnvError", "EnvErrorCode",
    "EnvOpen", "EnvReset", "EnvResetReply", "EnvSpec", "EnvStep", "EnvStepReply", "space_flat_size",
    "validate", "BadMagic", "Invalid", "Malformed", "NonFinite", "ShapeMismatch", "ShortHeader", "TooLarge",
    "UnknownKind", "UnsupportedVersion", "WrongKind",
]
