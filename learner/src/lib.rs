//! valex learner library, in layers: each module uses only those listed before it
//! (docs/design.md §1 "Layers"; `tests/layers.rs` checks it).
//!
//! - [`config`]: the whole experiment schema;
//! - [`nn`]: MLPs, activations, init, Adam, clipping, the shared trainer loop, tensor I/O;
//! - [`rl`]: distributions, GAE, normalisers, return scaling, batches;
//! - [`method`]: PPO, ICM, GAIL, the selector, and `Algo`, one iteration of M1/M2/M3;
//! - [`wire`]: learner types ↔ protocol messages;
//! - [`net`]: transport, ingest, queue, remote env;
//! - [`run`]: a training run (Algorithm 1), checkpoints, metrics, local actors;
//! - [`tools`]: evaluate, probe, router, ingest sink.

// `x % n == 0` stays: `is_multiple_of` needs Rust 1.87 and the workspace's rust-version is 1.85.
#![allow(clippy::manual_is_multiple_of)]

pub mod config;
pub mod method;
pub mod net;
pub mod nn;
pub mod rl;
pub mod run;
pub mod tools;
pub mod wire;
