//! Reinforcement-learning arithmetic on plain arrays: Gaussian policies' densities, GAE,
//! observation and return normalisers, return scaling of reward streams, batches and episode
//! summaries, where training goes. Below the methods, above `nn`; no I/O.

pub mod batch;
pub mod dist;
pub mod episodes;
pub mod gae;
pub mod normalize;
pub mod returns;
pub mod visits;
