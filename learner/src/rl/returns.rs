//! Reward streams (docs/design.md §2 "Rewards"): πi learns from the extrinsic stream
//! r_x = w_env · r_env, πe from the intrinsic stream r_i (ICM). Each stream is scaled by the
//! running std of its own discounted return and clipped to ±10 (Gymnasium's NormalizeReward),
//! with one scaler per actor: the chunks of one actor arrive in order, so each scaler follows
//! that actor's K env streams step by step as a local NormalizeReward wrapper would.

use std::collections::BTreeMap;

use anyhow::{Context, Result};

use crate::rl::batch::Batch;
use crate::rl::normalize::RewardScaler;

/// The return scalers of one stream, by actor id.
pub type Scalers = BTreeMap<String, RewardScaler>;

/// Scales `raw` (one value per batch row) in place, segment by segment.
pub fn scale(scalers: &mut Scalers, raw: &mut [f32], batch: &Batch, gamma: f64) -> Result<()> {
    for s in &batch.segments {
        let r = s.start..s.start + s.t * s.k;
        let ended: Vec<u8> =
            batch.terminated[r.clone()].iter().zip(&batch.truncated[r.clone()]).map(|(a, b)| a | b).collect();
        let scaler = scalers.entry(s.actor.clone()).or_insert_with(|| RewardScaler::new(s.k, gamma));
        if scaler.returns.len() != s.k {
            // The actor restarted with another K: its old return streams are meaningless.
            *scaler = RewardScaler::new(s.k, gamma);
        }
        let unscaled = raw[r.clone()].to_vec();
        scaler.scale_chunk(&unscaled, &ended, &mut raw[r]).with_context(|| format!("chunk of actor {}", s.actor))?;
    }
    Ok(())
}

pub fn mean(v: &[f32]) -> f64 {
    v.iter().map(|&x| x as f64).sum::<f64>() / v.len().max(1) as f64
}
