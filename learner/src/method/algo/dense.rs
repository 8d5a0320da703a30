//! `[dense_reward]`: whether the run's extrinsic reward is dense, read once from the first
//! batch, and the section's replacements when it is (docs/design.md §2).

use super::{component_seed, Algo};
use crate::method::sil::Sil;
use crate::method::UpdateStats;
use crate::rl::batch::Batch;

impl Algo {
    /// `[dense_reward]`: on the first update, whether the extrinsic reward is dense, and if so the
    /// section's replacements from now on (before any of them has acted: the first batch's
    /// choices depend on none of them, `segment` reaching the actors with the next weights).
    pub(super) fn classify_reward(&mut self, batch: &Batch, gail: Option<&[f32]>, stats: &mut UpdateStats) {
        let Some(min_nonzero) = self.dense.min_nonzero else { return };
        if self.dense_reward.is_none() {
            let nonzero = (0..batch.len())
                .filter(|&i| self.env_weight * batch.rewards[i] + gail.map_or(0.0, |g| self.gail_weight * g[i]) != 0.0)
                .count();
            let dense = nonzero as f64 >= min_nonzero * batch.len() as f64;
            if dense {
                self.apply_dense();
            }
            self.dense_reward = Some(dense);
            stats.reward_nonzero = Some(nonzero as f64 / batch.len() as f64);
        }
        stats.dense_reward = self.dense_reward;
    }

    /// The `[dense_reward]` replacements (also on restoring a run that found its reward dense).
    pub(in crate::method) fn apply_dense(&mut self) {
        let (explore, sil) = self.dense.applied(&self.explore_cfg, &self.sil_cfg);
        if sil.weight != self.sil_cfg.weight {
            let (d, a) = (self.spaces.obs_dim, self.spaces.act_dim);
            self.sil = sil.enabled().then(|| Sil::new(&sil, d, a, component_seed(self.run_seed, "sil")));
        }
        if let (Some(epochs), Some(pe)) = (explore.update_epochs, self.explore.as_mut()) {
            pe.cfg.update_epochs = epochs;
        }
        self.explore_cfg = explore;
        if let Some(share) = self.dense.target_exploit_share {
            self.target_exploit_share = Some(share);
        }
        if let Some(segment) = self.dense.segment {
            self.segment = segment;
        }
    }
}
