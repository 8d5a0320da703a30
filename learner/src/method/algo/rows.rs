//! Per-row helpers of an update: actions mapped to [−1, 1], and PPO on the rows one policy is
//! trained on (all, or those it chose).

use anyhow::Result;

use super::{Spaces, Targets};
use crate::method::ppo::{PpoBatch, PpoLearner};
use crate::method::PolicyStats;
use crate::nn::MlpWork;
use crate::rl::batch::Batch;
use crate::rl::dist;

/// Actions as the env executed them (clipped to its bounds; the wire carries them as sampled),
/// mapped to [−1, 1] so the ICM's inverse loss and the discriminator weigh every action
/// dimension alike.
pub(super) fn unit_actions(actions: &[f32], spaces: &Spaces) -> Vec<f32> {
    let a = spaces.act_dim;
    actions
        .iter()
        .enumerate()
        .map(|(i, &x)| {
            let (lo, hi) = (spaces.act_low[i % a], spaces.act_high[i % a]);
            2.0 * (x.clamp(lo, hi) - lo) / (hi - lo).max(f32::MIN_POSITIVE) - 1.0
        })
        .collect()
}

/// PPO toward `t` on all rows or on the rows `only` chose.
pub(super) fn train_policy(
    learner: &mut PpoLearner,
    obs: &[f32],
    t: &Targets,
    batch: &Batch,
    only: Option<u8>,
    lr: f32,
) -> Result<PolicyStats> {
    let n = batch.len();
    let (d, a) = (batch.obs_dim, batch.act_dim);
    let rows: Vec<usize> = match only {
        Some(code) => (0..n).filter(|&i| batch.selected[i] == code).collect(),
        None => (0..n).collect(),
    };
    let pick = |src: &[f32], w: usize| -> Vec<f32> {
        if only.is_none() {
            return src.to_vec();
        }
        rows.iter().flat_map(|&i| src[i * w..(i + 1) * w].iter().copied()).collect()
    };
    let std_mean = learner.ac.log_std.iter().map(|l| (*l as f64).exp()).sum::<f64>() / a as f64;
    if rows.is_empty() {
        return Ok(PolicyStats { ppo: None, kl_to_old: 0.0, std_mean, samples: 0, trace_mean: t.trace_mean });
    }
    let sub_obs = pick(obs, d);
    let m = rows.len();
    let mut work = MlpWork::default();
    let old_mu = learner.ac.policy_mean(&sub_obs, m, &mut work)?.to_vec();
    let old_log_std = learner.ac.log_std.clone();
    learner.set_lr(lr);
    let ppo = learner.update(&PpoBatch {
        obs: &sub_obs,
        actions: &pick(&batch.actions, a),
        behavior_logp: &pick(t.old_logp.as_deref().unwrap_or(&batch.behavior_logp), 1),
        advantages: &pick(&t.advantages, 1),
        returns: &pick(&t.returns, 1),
        old_values: &pick(&t.values, 1),
    })?;
    let new_mu = learner.ac.policy_mean(&sub_obs, m, &mut work)?;
    let kl_to_old = (0..m)
        .map(|i| dist::kl(&old_mu[i * a..(i + 1) * a], &old_log_std, &new_mu[i * a..(i + 1) * a], &learner.ac.log_std))
        .sum::<f64>()
        / m as f64;
    let std_mean = learner.ac.log_std.iter().map(|l| (*l as f64).exp()).sum::<f64>() / a as f64;
    Ok(PolicyStats { ppo: Some(ppo), kl_to_old, std_mean, samples: m, trace_mean: t.trace_mean })
}
