//! valex learner library. Numerics (`nn`, `dist`, `gae`, `ppo`, `icm`, `selector`, `normalize`, `algo`, `exported`)
//! never touch the network; `transport` and `remote_env` never touch numerics; `runner` and `evaluate` join them.

pub mod algo;
pub mod buffer;
pub mod checkpoint;
pub mod config;
pub mod demos;
pub mod dist;
pub mod evaluate;
pub mod exported;
pub mod gae;
pub mod gail;
pub mod icm;
pub mod ingest;
#[cfg(test)]
mod golden;
pub mod metrics;
pub mod nn;
pub mod normalize;
pub mod ppo;
pub mod probe;
pub mod queue;
pub mod remote_env;
pub mod router;
pub mod runner;
pub mod selector;
pub mod sink;
pub mod supervisor;
mod tls_files;
pub mod transport;
