use thiserror::Error;

/// Why a payload was refused. Each variant names the field or byte range at fault so a log line
/// alone tells what the sender got wrong.
#[derive(Debug, Error, Clone, PartialEq)]
pub enum ProtocolError {
    #[error("payload of {size} bytes exceeds the limit of {limit} bytes")]
    TooLarge { size: usize, limit: usize },
    #[error("payload of {size} bytes is shorter than the {need}-byte header")]
    ShortHeader { size: usize, need: usize },
    #[error("bad magic {found:02x?}: not a valex message")]
    BadMagic { found: [u8; 4] },
    #[error("protocol version {found} is not supported (this side speaks version {supported})")]
    UnsupportedVersion { found: u16, supported: u16 },
    #[error("unknown message kind {0}")]
    UnknownKind(u16),
    #[error("expected a {expected} message, got {found}")]
    WrongKind { expected: &'static str, found: &'static str },
    #[error("malformed {kind} body: {reason}")]
    Malformed { kind: &'static str, reason: String },
    #[error("{field}: expected {expected} elements, got {found}")]
    Shape { field: &'static str, expected: u64, found: u64 },
    #[error("{field}[{index}] is not finite")]
    NonFinite { field: &'static str, index: usize },
    #[error("{field}: {reason}")]
    Invalid { field: &'static str, reason: String },
}

impl ProtocolError {
    /// Every [`ProtocolError::reason`], in declaration order.
    pub const REASONS: [&'static str; 10] = [
        "too_large", "short_header", "bad_magic", "unsupported_version", "unknown_kind",
        "wrong_kind", "malformed", "shape", "non_finite", "invalid",
    ];

    /// The variant's name in snake case, as the Python mirror's `ProtocolError.reason`: the
    /// label refusals are counted under (`ingest/invalid/<reason>`).
    pub fn reason(&self) -> &'static str {
        Self::REASONS[match self {
            ProtocolError::TooLarge { .. } => 0,
            ProtocolError::ShortHeader { .. } => 1,
            ProtocolError::BadMagic { .. } => 2,
            ProtocolError::UnsupportedVersion { .. } => 3,
            ProtocolError::UnknownKind(_) => 4,
            ProtocolError::WrongKind { .. } => 5,
            ProtocolError::Malformed { .. } => 6,
            ProtocolError::Shape { .. } => 7,
            ProtocolError::NonFinite { .. } => 8,
            ProtocolError::Invalid { .. } => 9,
        }]
    }
}
