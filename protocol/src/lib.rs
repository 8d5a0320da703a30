//! The valex wire protocol.
//!
//! Every payload is an 8-byte header — magic `b"VALX"`, protocol version (u16 LE), message kind
//! (u16 LE) — followed by the message body in bincode 1.3.3 with fixed-width little-endian
//! integers and u64 length prefixes. `protocol/README.md` documents the bytes; the Python mirror
//! in `actor-py/valex/protocol/` implements the same layout and the same checks.
//!
//! Decoding never panics on input: it checks the size limit before reading, the header, the
//! body, that no bytes trail, and then [`Message::validate`] checks every length against its shape
//! fields and every float for finiteness.

mod codec;
mod error;
pub mod fuzz;
pub mod golden;
pub mod keys;
pub mod layout;
mod messages;
mod validate;

pub use codec::{decode, decode_any, decode_with_limit, encode, peek_header, AnyMessage, Header, Kind};
pub use error::ProtocolError;
pub use messages::*;
pub use validate::{MAX_LAYOUT_LEN, MAX_SPACE_SIZE};

/// First four bytes of every payload.
pub const MAGIC: [u8; 4] = *b"VALX";
/// Version of the byte layout; bump on any change to a message and update both implementations.
pub const PROTOCOL_VERSION: u16 = 3;
/// Size of the fixed header in bytes.
pub const HEADER_LEN: usize = 8;
/// Default maximum payload size, checked before decoding (64 MiB: a 2048 × 16 Rollout of a
/// 376-dim observation is ≈ 50 MB).
pub const DEFAULT_MAX_PAYLOAD: usize = 64 << 20;

/// A message type with its header kind and its post-decode checks.
pub trait Message: serde::Serialize + serde::de::DeserializeOwned {
    const KIND: Kind;
    /// Checks every length against its shape fields and every float for finiteness.
    fn validate(&self) -> Result<(), ProtocolError>;
}
