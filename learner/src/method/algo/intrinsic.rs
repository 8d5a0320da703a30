//! The intrinsic side of an update: r_i from the curiosity model trained on the batch (πe's
//! reward in M2 / M3, πi's bonus under `[bonus]`), and the πe thread's whole update.

use std::time::Instant;

use anyhow::{Context, Result};

use super::{targets, train_policy, Stages, Streams};
use crate::config::{ExploreConfig, OffPolicy};
use crate::method::curiosity::{Curiosity, CuriosityStats};
use crate::method::icm::IcmBatch;
use crate::method::ppo::PpoLearner;
use crate::method::{PolicyStats, UpdateStats};
use crate::rl::batch::Batch;
use crate::rl::returns::{self, mean, Scalers};

/// The intrinsic stream of one batch: the model's update, r_i before and after scaling, and the
/// model's training time.
pub(super) struct IntrinsicSide {
    stats: CuriosityStats,
    raw: Vec<f32>,
    pub(super) scaled: Vec<f32>,
    feature_rms: Option<f64>,
    secs: f64,
}

/// Trains the model on (s, a, s'), then r_i from the trained model, scaled by its own return
/// scaler when the model's `normalize_reward` is on.
pub(super) fn intrinsic_stream(
    curiosity: &mut Curiosity,
    scalers: &mut Scalers,
    s: &Streams<'_>,
    batch: &Batch,
    gamma: f32,
) -> Result<IntrinsicSide> {
    let start = Instant::now();
    let b = IcmBatch { obs: s.obs, next_obs: s.next_obs, actions: s.unit_actions };
    let (stats, raw) = curiosity.train_and_reward(&b)?;
    let secs = start.elapsed().as_secs_f64();
    let mut scaled = raw.clone();
    if curiosity.normalize_reward() {
        returns::scale(scalers, &mut scaled, batch, gamma as f64).context("scaling the intrinsic reward")?;
    }
    Ok(IntrinsicSide { stats, feature_rms: curiosity.feature_rms(), raw, scaled, secs })
}

impl IntrinsicSide {
    /// Into the update's figures (and r_i into `last`, for `[visits]`).
    pub(super) fn record(self, stats: &mut UpdateStats, stages: &mut Stages, last: &mut Option<Vec<f32>>) {
        match self.stats {
            CuriosityStats::Icm(i) => {
                stats.icm = Some(i);
                stages.record("icm", self.secs);
            }
            CuriosityStats::Rnd(r) => {
                stats.rnd = Some(r);
                stages.record("rnd", self.secs);
            }
        }
        stats.intrinsic_raw_mean = mean(&self.raw);
        stats.intrinsic_scaled_mean = mean(&self.scaled);
        stats.icm_feature_rms = self.feature_rms.unwrap_or(0.0);
        *last = Some(self.raw);
    }
}

/// What the πe thread updates: πe, the intrinsic reward's model and its scalers.
pub(super) struct Explorer<'a> {
    pub(super) pe: &'a mut PpoLearner,
    pub(super) curiosity: &'a mut Curiosity,
    pub(super) scalers: &'a mut Scalers,
    pub(super) cfg: &'a ExploreConfig,
    pub(super) off_policy: OffPolicy,
}

impl Explorer<'_> {
    /// The intrinsic model on (s, a, s'), r_i from the trained model scaled by its own return
    /// scaler, then Ve, GAE and PPO on πe from it (its advantage plus β times πi's
    /// `exploit_advantages` when `explore.extrinsic_weight` = β > 0), on the rows `only` chose
    /// or all.
    pub(super) fn train(
        self,
        s: &Streams<'_>,
        batch: &Batch,
        exploit_advantages: &[f32],
        only: Option<u8>,
        lr: f32,
        gamma: f32,
    ) -> Result<(IntrinsicSide, PolicyStats)> {
        let Explorer { pe, curiosity, scalers, cfg, off_policy } = self;
        let side = intrinsic_stream(curiosity, scalers, s, batch, gamma)?;
        let mut e = targets(pe, s, &side.scaled, batch, cfg.episodic, off_policy).context("GAE of πe")?;
        if cfg.extrinsic_weight > 0.0 {
            let beta = cfg.extrinsic_weight;
            e.advantages.iter_mut().zip(exploit_advantages).for_each(|(a, ax)| *a += beta * ax);
        }
        let explore = train_policy(pe, s.obs, &e, batch, only, lr).context("PPO update of πe")?;
        Ok((side, explore))
    }
}
