//! `[guard]`: numbers that pass the decoder (finite, well-formed) but would poison training, and
//! when a run that meets them stops (docs/design.md §2 "Bad numbers", docs/usage.md).

use anyhow::{bail, Result};
use serde::{Deserialize, Serialize};

/// The largest bound a user may set: its square (an observation's variance, shipped as f32 in
/// every Weights message) must stay below f32::MAX ≈ 3.4e38.
pub const MAX_BOUND: f64 = 1e18;

#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct GuardConfig {
    /// Largest |value| of an observation (`obs`, `final_obs`) a chunk may carry; a chunk with a
    /// larger one is refused. Default 1e10: MuJoCo itself treats a state beyond 1e10 as a
    /// diverged simulation (mjMAXVAL) and resets it.
    pub max_abs_obs: f64,
    /// Largest |reward| a chunk may carry; a chunk with a larger one is refused. Default 1e10.
    pub max_abs_reward: f64,
    /// Chunks of one actor refused in a row (by the decoder or a bound above) before the run
    /// stops with an error naming the actor, the field and the value. Each refusal asks the
    /// actor for the chunk again (Resync).
    pub max_refused_chunks: u32,
    /// Optimiser steps of one model (πi, πe, ICM, discriminator) skipped in a row for a
    /// non-finite gradient before the run stops.
    pub max_skipped_steps: u32,
}

impl Default for GuardConfig {
    fn default() -> Self {
        GuardConfig { max_abs_obs: 1e10, max_abs_reward: 1e10, max_refused_chunks: 5, max_skipped_steps: 100 }
    }
}

impl GuardConfig {
    pub fn validate(&self) -> Result<()> {
        for (key, b) in [("guard.max_abs_obs", self.max_abs_obs), ("guard.max_abs_reward", self.max_abs_reward)] {
            if !(b > 0.0 && b <= MAX_BOUND) {
                bail!("{key} must lie in (0, {MAX_BOUND:e}], not {b}");
            }
        }
        if self.max_refused_chunks == 0 || self.max_skipped_steps == 0 {
            bail!("guard.max_refused_chunks and guard.max_skipped_steps must be at least 1");
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bounds_and_counts_are_checked() {
        assert!(GuardConfig::default().validate().is_ok());
        for bad in [0.0, -1.0, 1e19, f64::NAN, f64::INFINITY] {
            assert!(GuardConfig { max_abs_obs: bad, ..GuardConfig::default() }.validate().is_err(), "{bad}");
            assert!(GuardConfig { max_abs_reward: bad, ..GuardConfig::default() }.validate().is_err(), "{bad}");
        }
        assert!(GuardConfig { max_refused_chunks: 0, ..GuardConfig::default() }.validate().is_err());
        assert!(GuardConfig { max_skipped_steps: 0, ..GuardConfig::default() }.validate().is_err());
    }
}
