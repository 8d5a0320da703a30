//! valex learner library. Numerics (`nn`, `dist`, `gae`, `ppo`, `icm`, `selector`, `normalize`, `algo`) never touch
//! the network; `transport` never touches numerics; `runner` joins them.

pub mod algo;
pub mod buffer;
pub mod checkpoint;
pub mod config;
pub mod demos;
pub mod dist;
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
pub mod runner;
pub mod selector;
pub mod sink;
pub mod supervisor;
pub mod transport;
