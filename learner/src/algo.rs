//! The method (paper's M1; M2/M3 extend it): from an assembled batch to updated policies, and
//! from policies to the Weights actors act with.
//!
//! One iteration, for the batch collected under version v:
//! 1. normalise s and s' with the observation statistics shipped in v (so the first epoch's
//!    ratio is exactly 1 for on-policy data; in async mode a chunk made under an older version
//!    sees statistics that moved since, one more reason to bound the policy lag);
//! 2. πi's reward r_x = w_env · r_env, scaled by the running std of its discounted return per
//!    actor stream and clipped to ±10;
//! 3. V(s), V(s') and GAE per chunk (truncation bootstraps with V(final obs));
//! 4. the PPO update;
//! 5. fold the batch's raw observations into the statistics shipped with v + 1.

use std::collections::BTreeMap;

use anyhow::{Context, Result};
use serde::{Deserialize, Serialize};
use valex_protocol::{Activation as WireActivation, Dense, Method, ObsNorm, PolicyParams, RolloutPlan, Weights};

use crate::buffer::Batch;
use crate::config::Config;
use crate::gae::gae;
use crate::nn::Activation;
use crate::normalize::{ObsNormalizer, RewardScaler};
use crate::ppo::{ActorCritic, PpoBatch, PpoLearner, PpoStats};

/// The run's spaces, fixed by the first accepted Hello (or a checkpoint).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Spaces {
    pub env_id: String,
    pub obs_dim: usize,
    pub act_dim: usize,
    pub act_low: Vec<f32>,
    pub act_high: Vec<f32>,
}

/// Figures of one update, for metrics.
#[derive(Debug, Clone, Default, Serialize)]
pub struct UpdateStats {
    pub exploit: PpoStats,
    pub batch_steps: usize,
    pub exploit_share: f64,
    pub policy_lag_mean: f64,
    pub learning_rate: f32,
    pub reward_raw_mean: f64,
    pub reward_scaled_mean: f64,
}

pub struct Algo {
    pub method: Method,
    pub spaces: Spaces,
    pub exploit: PpoLearner,
    pub obs_norm: ObsNormalizer,
    /// One scaler per actor: each holds the discounted return of that actor's K env streams.
    pub reward_scalers: BTreeMap<String, RewardScaler>,
    pub lambda: f32,
    env_weight: f32,
    normalize_reward: bool,
}

impl Algo {
    pub fn new(cfg: &Config, spaces: Spaces) -> Result<Algo> {
        let exploit = PpoLearner::new(spaces.obs_dim, spaces.act_dim, cfg.ppo.clone(), cfg.run.seed)
            .context("building πi")?;
        Ok(Algo {
            method: cfg.run.method,
            obs_norm: ObsNormalizer::new(spaces.obs_dim),
            spaces,
            exploit,
            reward_scalers: BTreeMap::new(),
            env_weight: cfg.reward.env_weight,
            normalize_reward: cfg.reward.normalize,
            lambda: cfg.selector.lambda,
        })
    }

    /// One PPO iteration on `batch` (collected under the current version). `progress` ∈ [0, 1)
    /// is the share of iterations already done, for linear LR annealing.
    pub fn update(&mut self, batch: &Batch, progress: f64) -> Result<UpdateStats> {
        let (n, d) = (batch.len(), self.spaces.obs_dim);
        anyhow::ensure!(n > 0, "empty batch");
        let mut obs = vec![0f32; n * d];
        let mut next_obs = vec![0f32; n * d];
        self.obs_norm.normalize(&batch.obs, &mut obs)?;
        self.obs_norm.normalize(&batch.next_obs, &mut next_obs)?;

        let rewards = self.extrinsic_rewards(batch)?;
        let values = self.exploit.values(&obs, n)?;
        let next_values = self.exploit.values(&next_obs, n)?;
        let gamma = self.exploit.cfg.gamma;
        let lam = self.exploit.cfg.gae_lambda;
        let mut advantages = Vec::with_capacity(n);
        let mut returns = Vec::with_capacity(n);
        for s in &batch.segments {
            let r = s.start..s.start + s.t * s.k;
            let (adv, ret) = gae(
                &rewards[r.clone()],
                &values[r.clone()],
                &next_values[r.clone()],
                &batch.terminated[r.clone()],
                &batch.truncated[r],
                s.t,
                s.k,
                gamma,
                lam,
            )?;
            advantages.extend(adv);
            returns.extend(ret);
        }

        let cfg = &self.exploit.cfg;
        let lr = if cfg.anneal_lr { ((1.0 - progress) * cfg.learning_rate as f64) as f32 } else { cfg.learning_rate };
        self.exploit.set_lr(lr);
        let stats = self.exploit.update(&PpoBatch {
            obs: &obs,
            actions: &batch.actions,
            behavior_logp: &batch.behavior_logp,
            advantages: &advantages,
            returns: &returns,
            old_values: &values,
        })?;
        self.obs_norm.update(&batch.obs)?;
        Ok(UpdateStats {
            exploit: stats,
            batch_steps: n,
            exploit_share: batch.exploit_share(),
            policy_lag_mean: batch.total_lag as f64 / batch.segments.len().max(1) as f64,
            learning_rate: lr,
            reward_raw_mean: mean(&batch.rewards),
            reward_scaled_mean: mean(&rewards),
        })
    }

    /// r_x = w_env · r_env, then per-actor return scaling (chunks of one actor arrive in order).
    fn extrinsic_rewards(&mut self, batch: &Batch) -> Result<Vec<f32>> {
        let mut out: Vec<f32> = batch.rewards.iter().map(|r| r * self.env_weight).collect();
        if !self.normalize_reward {
            return Ok(out);
        }
        let gamma = self.exploit.cfg.gamma as f64;
        for s in &batch.segments {
            let r = s.start..s.start + s.t * s.k;
            let ended: Vec<u8> = batch.terminated[r.clone()].iter().zip(&batch.truncated[r.clone()]).map(|(a, b)| a | b).collect();
            let scaler = self.reward_scalers.entry(s.actor.clone()).or_insert_with(|| RewardScaler::new(s.k, gamma));
            if scaler.returns.len() != s.k {
                // The actor restarted with another K: its old return streams are meaningless.
                *scaler = RewardScaler::new(s.k, gamma);
            }
            let raw = out[r.clone()].to_vec();
            scaler.scale_chunk(&raw, &ended, &mut out[r])?;
        }
        Ok(out)
    }

    /// What actors need to act with the current policies.
    pub fn weights(&self, version: u64, plan: RolloutPlan) -> Weights {
        let rms = &self.obs_norm.rms;
        Weights {
            version,
            method: self.method,
            lambda: self.lambda,
            obs_dim: self.spaces.obs_dim as u32,
            act_dim: self.spaces.act_dim as u32,
            act_low: self.spaces.act_low.clone(),
            act_high: self.spaces.act_high.clone(),
            obs_norm: ObsNorm {
                mean: rms.mean.iter().map(|&m| m as f32).collect(),
                var: rms.var.iter().map(|&v| v as f32).collect(),
                eps: self.obs_norm.eps as f32,
                clip: self.obs_norm.clip,
            },
            plan,
            exploit: policy_params(&self.exploit.ac),
            explore: None,
        }
    }
}

fn mean(v: &[f32]) -> f64 {
    v.iter().map(|&x| x as f64).sum::<f64>() / v.len().max(1) as f64
}

fn wire_activation(a: Activation) -> WireActivation {
    match a {
        Activation::Identity => WireActivation::Identity,
        Activation::Tanh => WireActivation::Tanh,
        Activation::Relu => WireActivation::Relu,
    }
}

/// The policy half of an actor-critic, as the wire carries it.
pub fn policy_params(ac: &ActorCritic) -> PolicyParams {
    PolicyParams {
        layers: ac
            .policy_layers()
            .into_iter()
            .map(|l| Dense {
                in_dim: l.in_dim as u32,
                out_dim: l.out_dim as u32,
                activation: wire_activation(l.activation),
                weight: l.weight.to_vec(),
                bias: l.bias.to_vec(),
            })
            .collect(),
        log_std: ac.log_std.clone(),
    }
}

#[cfg(test)]
mod tests {
    //! Golden inference case for the Python actor: πi and πe as the wire ships them
    //! ([`policy_params`]), an observation normaliser, raw observations and actions, and what the
    //! learner computes from them — normalised observations, both means, both log-probs, the
    //! selector's KL. `tests/test_policy_golden.py` recomputes it with the actor's numpy code.
    use super::policy_params;
    use crate::{dist, nn::MlpWork, normalize::ObsNormalizer, ppo::ActorCritic};
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;
    use serde_json::{json, Value};

    const N: usize = 16;
    const OBS: usize = 11;
    const ACT: usize = 3;

    fn case() -> Value {
        let mut rng = ChaCha8Rng::seed_from_u64(20261214);
        let mut pi_i = ActorCritic::new(OBS, ACT, &[64, 64], 1).unwrap();
        let mut pi_e = ActorCritic::new(OBS, ACT, &[64, 64], 2).unwrap();
        // Trained policies are not at their initialisation: perturb so outputs are far from 0 and
        // tanh works in its non-linear range.
        for ac in [&mut pi_i, &mut pi_e] {
            for p in ac.policy.params_mut() {
                *p += rng.random_range(-0.3f32..0.3);
            }
            for l in ac.log_std.iter_mut() {
                *l = rng.random_range(-1.0f32..0.5);
            }
        }
        let mut norm = ObsNormalizer::new(OBS);
        let stats: Vec<f32> = (0..200 * OBS).map(|_| rng.random_range(-3.0f32..5.0)).collect();
        norm.update(&stats).unwrap();
        // Some observations far outside the statistics, so the ±clip is exercised.
        let obs_raw: Vec<f32> = (0..N * OBS).map(|i| if i % 17 == 0 { 80.0 } else { rng.random_range(-4.0f32..6.0) }).collect();
        let actions: Vec<f32> = (0..N * ACT).map(|_| rng.random_range(-1.5f32..1.5)).collect();

        let mut obs = vec![0f32; N * OBS];
        norm.normalize(&obs_raw, &mut obs).unwrap();
        let mut work = MlpWork::default();
        let mean_i = pi_i.policy_mean(&obs, N, &mut work).unwrap().to_vec();
        let mean_e = pi_e.policy_mean(&obs, N, &mut work).unwrap().to_vec();
        let rows = |m: &[f32], ls: &[f32]| -> Vec<f32> {
            (0..N).map(|n| dist::log_prob(&actions[n * ACT..(n + 1) * ACT], &m[n * ACT..(n + 1) * ACT], ls)).collect()
        };
        let logp_i = rows(&mean_i, &pi_i.log_std);
        let logp_e = rows(&mean_e, &pi_e.log_std);
        let kl: Vec<f64> = (0..N)
            .map(|n| dist::kl(&mean_i[n * ACT..(n + 1) * ACT], &pi_i.log_std, &mean_e[n * ACT..(n + 1) * ACT], &pi_e.log_std))
            .collect();
        json!({
            "about": "Policy inference case written by learner/src/algo.rs (tests), checked by tests/test_policy_golden.py",
            "n": N, "obs_dim": OBS, "act_dim": ACT,
            "exploit": policy_params(&pi_i),
            "explore": policy_params(&pi_e),
            "obs_norm": {
                "mean": norm.rms.mean.iter().map(|&m| m as f32).collect::<Vec<_>>(),
                "var": norm.rms.var.iter().map(|&v| v as f32).collect::<Vec<_>>(),
                "eps": norm.eps as f32, "clip": norm.clip
            },
            "obs_raw": obs_raw, "actions": actions,
            "expected": { "obs": obs, "mean_i": mean_i, "mean_e": mean_e, "logp_i": logp_i, "logp_e": logp_e, "kl": kl }
        })
    }

    #[test]
    fn golden_actor_policy_case() {
        // Through text once, so both sides hold what a JSON reader sees.
        let fresh: Value = serde_json::from_str(&case().to_string()).unwrap();
        crate::golden::check_or_regenerate("actor_policy_case.json", &fresh);
    }
}
