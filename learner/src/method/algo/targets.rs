//! What each policy's PPO update learns toward (docs/design.md §2 "Which steps each policy
//! learns from"): V(s) and, per chunk, GAE's or V-trace's advantages and value targets, and for
//! `"vtrace_clip_old"` the log-probs PPO's ratio is then taken against.

use anyhow::Result;

use super::Streams;
use crate::config::OffPolicy;
use crate::method::ppo::{ActorCritic, PpoLearner};
use crate::nn::MlpWork;
use crate::rl::batch::Batch;
use crate::rl::dist;
use crate::rl::gae::{self, gae};
use crate::rl::returns::mean;

/// What one policy's PPO step learns toward: V(s) and, from GAE or V-trace per chunk, advantages and
/// value targets.
pub(super) struct Targets {
    pub(super) values: Vec<f32>,
    pub(super) advantages: Vec<f32>,
    pub(super) returns: Vec<f32>,
    /// Mean V-trace weight, when traced.
    pub(super) trace_mean: Option<f64>,
    /// log π_old(a|s) of every step, for PPO's ratio instead of the behaviour's
    /// (`"vtrace_clip_old"`).
    pub(super) old_logp: Option<Vec<f32>>,
}

/// V(s), V(s'), GAE or V-trace per chunk (`off_policy`). `episodic = false` treats every
/// termination as a time limit (bootstrap from V(s'), the trace still cut), for πe's
/// non-episodic intrinsic returns.
pub(super) fn targets(
    learner: &mut PpoLearner,
    s: &Streams<'_>,
    rewards: &[f32],
    batch: &Batch,
    episodic: bool,
    off_policy: OffPolicy,
) -> Result<Targets> {
    let n = batch.len();
    let values = learner.values(s.obs, n)?;
    let next_values = learner.values(s.next_obs, n)?;
    let logp = match off_policy {
        OffPolicy::Gae => None,
        OffPolicy::Vtrace | OffPolicy::VtraceClipOld => Some(log_probs(&learner.ac, s.obs, batch)?),
    };
    // ρ = min(1, π(a|s) / μ(a|s)): π the policy before its update, μ whichever acted.
    let rho: Option<Vec<f32>> =
        logp.as_ref().map(|l| l.iter().zip(&batch.behavior_logp).map(|(l, b)| (l - b).min(0.0).exp()).collect());
    let (gamma, lam) = (learner.cfg.gamma, learner.cfg.gae_lambda);
    let (advantages, returns) = per_chunk(rewards, &values, &next_values, rho.as_deref(), batch, episodic, gamma, lam)?;
    let trace_mean = rho.as_deref().map(mean);
    let old_logp = logp.filter(|_| off_policy == OffPolicy::VtraceClipOld);
    Ok(Targets { values, advantages, returns, trace_mean, old_logp })
}

/// GAE (or, with `rho`, V-trace) advantages and value targets chunk by chunk. `episodic = false`
/// treats every termination as a time limit.
#[allow(clippy::too_many_arguments)] // the recursion's inputs, each a plain slice or scalar
pub(super) fn per_chunk(
    rewards: &[f32],
    values: &[f32],
    next_values: &[f32],
    rho: Option<&[f32]>,
    batch: &Batch,
    episodic: bool,
    gamma: f32,
    lam: f32,
) -> Result<(Vec<f32>, Vec<f32>)> {
    let n = batch.len();
    let (mut advantages, mut returns) = (Vec::with_capacity(n), Vec::with_capacity(n));
    for seg in &batch.segments {
        let r = seg.start..seg.start + seg.t * seg.k;
        let (terminated, truncated) = if episodic {
            (batch.terminated[r.clone()].to_vec(), batch.truncated[r.clone()].to_vec())
        } else {
            let ends = batch.terminated[r.clone()].iter().zip(&batch.truncated[r.clone()]).map(|(a, b)| a | b);
            (vec![0u8; r.len()], ends.collect())
        };
        let (rw, v, nv) = (&rewards[r.clone()], &values[r.clone()], &next_values[r.clone()]);
        let (adv, ret) = match rho {
            None => gae(rw, v, nv, &terminated, &truncated, seg.t, seg.k, gamma, lam)?,
            Some(rho) => gae::vtrace(rw, v, nv, &terminated, &truncated, &rho[r], seg.t, seg.k, gamma, lam)?,
        };
        advantages.extend(adv);
        returns.extend(ret);
    }
    Ok((advantages, returns))
}

/// log π(a|s) of every step of the batch.
fn log_probs(ac: &ActorCritic, obs: &[f32], batch: &Batch) -> Result<Vec<f32>> {
    let (n, a) = (batch.len(), batch.act_dim);
    let mut work = MlpWork::default();
    let mu = ac.policy_mean(obs, n, &mut work)?;
    Ok((0..n)
        .map(|i| {
            let rows = i * a..(i + 1) * a;
            dist::log_prob(&batch.actions[rows.clone()], &mu[rows], &ac.log_std)
        })
        .collect())
}
