//! Commands beside training: evaluation of an exported policy on a served env, the transport
//! probe, a bare router, and the ingest-only sink that measures a host.

pub mod evaluate;
pub mod probe;
pub mod router;
pub mod sink;
