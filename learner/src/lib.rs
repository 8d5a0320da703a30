//! valex learner library.

pub mod dist;
pub mod gae;
#[cfg(test)]
mod golden;
pub mod nn;
pub mod normalize;
pub mod ppo;
