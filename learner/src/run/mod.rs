//! A training run: start-up, the loop of Algorithm 1 over collected batches, local actors,
//! metrics, checkpoints and the exported policy.

pub mod checkpoint;
pub mod metrics;
pub mod runner;
pub mod supervisor;

pub use runner::{train, Interrupted, Summary};
