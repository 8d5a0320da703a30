//! valex learner library.

pub mod dist;
pub mod gae;
pub mod nn;
pub mod normalize;
pub mod ppo;
