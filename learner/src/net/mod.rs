//! The network side: the zenoh session and its keys, TLS file checks, the ingest path (decode,
//! validate, a fair bounded queue, admission of chunks, counters) and the client of a served env.
//! Bytes and protocol messages only: nothing here touches numerics.

pub mod admission;
pub mod counters;
pub mod ingest;
pub mod queue;
pub mod remote_env;
mod tls_files;
pub mod transport;
