//! valex learner library. Numerics (`nn`, `dist`, `gae`, `ppo`, `normalize`) never touch the
//! network; `transport` never touches numerics; the runner joins them.

pub mod dist;
pub mod gae;
pub mod nn;
pub mod normalize;
pub mod ppo;
pub mod probe;
pub mod transport;
