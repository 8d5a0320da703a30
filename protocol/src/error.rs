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
    /// The variant's name in snake case: the Python decoder's `ProtocolError.reason`, so both
    /// sides (and the learner's `ingest/invalid_<reason>` counters) name a refusal alike.
    pub fn reason(&self) -> &'static str {
        match self {
            ProtocolError::TooLarge { .. } => "too_large",
            ProtocolError::ShortHeader { .. } => "short_header",
            ProtocolError::BadMagic { .. } => "bad_magic",
            ProtocolError::UnsupportedVersion { .. } => "unsupported_version",
            ProtocolError::UnknownKind(_) => "unknown_kind",
            ProtocolError::WrongKind { .. } => "wrong_kind",
            ProtocolError::Malformed { .. } => "malformed",
            ProtocolError::Shape { .. } => "shape",
            ProtocolError::NonFinite { .. } => "non_finite",
            ProtocolError::Invalid { .. } => "invalid",
        }
    }
}
