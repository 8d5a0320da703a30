//! A training run: start-up and stop (`setup`), the loop of Algorithm 1 (`train`), the actors
//! as the learner sees them (`events`), collection of a batch (`collect`), what each iteration
//! reports (`report`, `metrics`), chunks refused for bad numbers (`guard`), checkpoints and the exported policy, local actor processes
//! (`supervisor`).

pub mod checkpoint;
mod collect;
mod events;
mod guard;
pub mod metrics;
mod report;
mod setup;
pub mod supervisor;
mod train;

pub use events::{EvalResult, Interrupted};
pub use train::{train, Summary};
