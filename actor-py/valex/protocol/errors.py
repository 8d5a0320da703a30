"""The one exception of the protocol, and a named subclass for each way a payload is refused."""


class ProtocolError(ValueError):
    """A payload was refused. ``reason`` is one of the Rust ``ProtocolError`` variants in snake case:
    too_large, short_header, bad_magic, unsupported_version, unknown_kind, wrong_kind, malformed,
    shape, non_finite, invalid; each has its subclass below."""

    def __init__(self, reason: str, message: str):
        super().__init__(message)
        self.reason = reason


class _Named(ProtocolError):
    REASON = ""

    def __init__(self, message: str):
        super().__init__(self.REASON, message)


class TooLarge(_Named):
    """The payload exceeds the size limit."""

    REASON = "too_large"


class ShortHeader(_Named):
    """Fewer bytes than the 8-byte header."""

    REASON = "short_header"


class BadMagic(_Named):
    """Not a valex message."""

    REASON = "bad_magic"


class UnsupportedVersion(_Named):
    """Another protocol version."""

    REASON = "unsupported_version"


class UnknownKind(_Named):
    """A message kind this side does not know."""

    REASON = "unknown_kind"


class WrongKind(_Named):
    """A valid message of another kind than the one expected."""

    REASON = "wrong_kind"


class Malformed(_Named):
    """The body does not parse: short, trailing bytes, bad tags or UTF-8."""

    REASON = "malformed"


class ShapeMismatch(_Named):
    """An array's length disagrees with its shape fields."""

    REASON = "shape"


class NonFinite(_Named):
    """A float is NaN or infinite where it must be finite."""

    REASON = "non_finite"


class Invalid(_Named):
    """A value breaks a rule of the protocol (zero sizes, bounds, flags, layer chain)."""

    REASON = "invalid"
