class ProtocolError(ValueError):
    """A payload was refused. ``reason`` is one of the Rust ``ProtocolError`` variants in snake case:
    too_large, short_header, bad_magic, unsupported_version, unknown_kind, wrong_kind, malformed,
    shape, non_finite, invalid."""

    def __init__(self, reason: str, message: str):
        super().__init__(message)
        self.reason = reason
