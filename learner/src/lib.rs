//! valex learner library: numerics (nn, dist, ppo, ...), the transport, and the runner that joins them.

pub mod probe;
pub mod transport;
