//! The paper's methods M1, M2, M3: PPO for πi and πe, the ICM, GAIL and its demonstrations, the
//! Policy Selector, and [`Algo`], which runs one iteration of them on an assembled batch. Pure
//! numerics on learner types: no network, no files but the ones it is handed.

mod actor_critic;
mod algo;
mod critic;
pub mod curiosity;
pub mod demos;
pub mod exported;
pub mod gail;
#[cfg(test)]
pub(crate) mod golden;
mod health;
pub mod icm;
pub mod ppo;
pub mod rnd;
pub mod selector;
mod share;
pub mod sil;
pub mod snapshot;
mod state;
mod stats;

pub use algo::{component_seed, Algo, Spaces};
pub use state::{AlgoState, RngState, Saved};
pub use stats::{PolicyStats, UpdateStats};
