//! Header + bincode body. The only module that knows the encoding, so it can be swapped.

use bincode::Options;
use serde::{Deserialize, Serialize};

use crate::{
    Control, EnvReply, EnvRequest, EpisodeStats, Hello, Message, ProtocolError, Rollout, Weights, DEFAULT_MAX_PAYLOAD,
    HEADER_LEN, MAGIC, PROTOCOL_VERSION,
};

/// Message kind carried in the header (u16 LE).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[repr(u16)]
pub enum Kind {
    Hello = 1,
    Rollout = 2,
    Weights = 3,
    EpisodeStats = 4,
    Control = 5,
    EnvRequest = 6,
    EnvReply = 7,
}

impl Kind {
    pub fn from_u16(v: u16) -> Option<Kind> {
        Some(match v {
            1 => Kind::Hello,
            2 => Kind::Rollout,
            3 => Kind::Weights,
            4 => Kind::EpisodeStats,
            5 => Kind::Control,
            6 => Kind::EnvRequest,
            7 => Kind::EnvReply,
            _ => return None,
        })
    }

    pub fn name(self) -> &'static str {
        match self {
            Kind::Hello => "Hello",
            Kind::Rollout => "Rollout",
            Kind::Weights => "Weights",
            Kind::EpisodeStats => "EpisodeStats",
            Kind::Control => "Control",
            Kind::EnvRequest => "EnvRequest",
            Kind::EnvReply => "EnvReply",
        }
    }
}

/// The decoded fixed header.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Header {
    pub version: u16,
    pub kind: Kind,
}

/// Any message, for receivers that dispatch on the header kind.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub enum AnyMessage {
    Hello(Hello),
    Rollout(Rollout),
    Weights(Weights),
    EpisodeStats(EpisodeStats),
    Control(Control),
    EnvRequest(EnvRequest),
    EnvReply(EnvReply),
}

// fixint + explicit limit: `DefaultOptions::new()` alone would be varint and disagree with Python.
fn options(limit: u64) -> impl Options {
    bincode::DefaultOptions::new().with_fixint_encoding().with_little_endian().reject_trailing_bytes().with_limit(limit)
}

/// Encodes header and body into one buffer (one allocation, sized up front).
pub fn encode<M: Message>(msg: &M) -> Vec<u8> {
    let opts = bincode::DefaultOptions::new().with_fixint_encoding().with_little_endian();
    let body = opts.serialized_size(msg).unwrap_or(0) as usize;
    let mut out = Vec::with_capacity(HEADER_LEN + body);
    out.extend_from_slice(&MAGIC);
    out.extend_from_slice(&PROTOCOL_VERSION.to_le_bytes());
    out.extend_from_slice(&(M::KIND as u16).to_le_bytes());
    // Serialising these plain-data types into a Vec has no failure mode.
    opts.serialize_into(&mut out, msg).expect("bincode serialisation into a Vec");
    out
}

/// Reads and checks the fixed header: magic, version, known kind.
pub fn peek_header(bytes: &[u8]) -> Result<Header, ProtocolError> {
    if bytes.len() < HEADER_LEN {
        return Err(ProtocolError::ShortHeader { size: bytes.len(), need: HEADER_LEN });
    }
    let found: [u8; 4] = bytes[0..4].try_into().expect("4 bytes");
    if found != MAGIC {
        return Err(ProtocolError::BadMagic { found });
    }
    let version = u16::from_le_bytes([bytes[4], bytes[5]]);
    if version != PROTOCOL_VERSION {
        return Err(ProtocolError::UnsupportedVersion { found: version, supported: PROTOCOL_VERSION });
    }
    let raw = u16::from_le_bytes([bytes[6], bytes[7]]);
    let kind = Kind::from_u16(raw).ok_or(ProtocolError::UnknownKind(raw))?;
    Ok(Header { version, kind })
}

/// Decodes and validates one message of type `M` under [`DEFAULT_MAX_PAYLOAD`].
pub fn decode<M: Message>(bytes: &[u8]) -> Result<M, ProtocolError> {
    decode_with_limit(bytes, DEFAULT_MAX_PAYLOAD)
}

/// Decodes and validates one message of type `M`, refusing payloads over `limit` bytes unread.
pub fn decode_with_limit<M: Message>(bytes: &[u8], limit: usize) -> Result<M, ProtocolError> {
    if bytes.len() > limit {
        return Err(ProtocolError::TooLarge { size: bytes.len(), limit });
    }
    let header = peek_header(bytes)?;
    if header.kind != M::KIND {
        return Err(ProtocolError::WrongKind { expected: M::KIND.name(), found: header.kind.name() });
    }
    let body = &bytes[HEADER_LEN..];
    let msg: M = options(body.len() as u64)
        .deserialize(body)
        .map_err(|e| ProtocolError::Malformed { kind: M::KIND.name(), reason: e.to_string() })?;
    msg.validate()?;
    Ok(msg)
}

/// Decodes whichever message the header announces.
pub fn decode_any(bytes: &[u8]) -> Result<AnyMessage, ProtocolError> {
    if bytes.len() > DEFAULT_MAX_PAYLOAD {
        return Err(ProtocolError::TooLarge { size: bytes.len(), limit: DEFAULT_MAX_PAYLOAD });
    }
    Ok(match peek_header(bytes)?.kind {
        Kind::Hello => AnyMessage::Hello(decode(bytes)?),
        Kind::Rollout => AnyMessage::Rollout(decode(bytes)?),
        Kind::Weights => AnyMessage::Weights(decode(bytes)?),
        Kind::EpisodeStats => AnyMessage::EpisodeStats(decode(bytes)?),
        Kind::Control => AnyMessage::Control(decode(bytes)?),
        Kind::EnvRequest => AnyMessage::EnvRequest(decode(bytes)?),
        Kind::EnvReply => AnyMessage::EnvReply(decode(bytes)?),
    })
}

impl AnyMessage {
    pub fn encode(&self) -> Vec<u8> {
        match self {
            AnyMessage::Hello(m) => encode(m),
            AnyMessage::Rollout(m) => encode(m),
            AnyMessage::Weights(m) => encode(m),
            AnyMessage::EpisodeStats(m) => encode(m),
            AnyMessage::Control(m) => encode(m),
            AnyMessage::EnvRequest(m) => encode(m),
            AnyMessage::EnvReply(m) => encode(m),
        }
    }
}
