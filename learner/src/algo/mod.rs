//! The method (paper's M1, M2, M3): from an assembled batch to updated policies, and from
//! policies to the Weights actors act with (docs/design.md §2).
//!
//! One iteration, for the batch collected under version v, in named stages, each timed
//! (`time/update/<stage>`):
//! 1. `normalise`: s and s' with the observation statistics shipped in v (so the first epoch's
//!    ratio is exactly 1 for on-policy data);
//! 2. `icm` (M2, M3): train the ICM on (s, a, s'), then r_i = η/2‖φ̂(s') − φ(s')‖² from the trained
//!    model;
//! 3. `gail` (M3): train the discriminator on the batch against as many demonstration pairs,
//!    then r_gail from the trained model (−log(1 − D), or its logit: `gail.reward`);
//! 4. `rewards`: r_x = w_env · r_env (+ w_gail · r_gail for M3) and r_i, each stream scaled by
//!    its own per-actor return scaler before the weighted sum;
//! 5. `selector` (M2, M3): D and the choices the actors recorded, checked against the learner's
//!    own D on chunks of version v;
//! 6. `exploit` (M1) or `policies` (M2, M3): Vi, GAE, PPO on πi from r_x, and beside it on
//!    a second thread Ve, GAE, PPO on πe from r_i;
//! 7. `obs_stats`: fold the batch's raw observations into the statistics shipped with v + 1.
//!
//! Both policies learn from every step with the behaviour log-prob in the PPO ratio
//! (`policy_data = "all"`), or each from the steps it chose (`"own"`, an ablation); GAE always
//! runs over the whole trajectory, whoever acted.

pub mod reward;
pub mod snapshot;

use std::time::Instant;

use anyhow::{Context, Result};
use serde::{Deserialize, Serialize};
use valex_protocol::{Activation as WireActivation, Dense, Method, ObsNorm, PolicyParams, RolloutPlan, Weights};

use crate::buffer::Batch;
use crate::config::{Config, PolicyData};
use crate::demos::Demos;
use crate::dist;
use crate::gae::gae;
use crate::gail::{Gail, GailStats, Pairs};
use crate::icm::{Icm, IcmBatch, IcmStats};
use crate::nn::{Activation, MlpWork};
use crate::normalize::ObsNormalizer;
use crate::ppo::{ActorCritic, PpoBatch, PpoLearner, PpoStats};
use crate::selector::{self, SelectorStats, EXPLOIT, EXPLORE};
use reward::{mean, Scalers};

/// The run's spaces, fixed by the first accepted Hello (or a checkpoint).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Spaces {
    pub env_id: String,
    pub obs_dim: usize,
    pub act_dim: usize,
    pub act_low: Vec<f32>,
    pub act_high: Vec<f32>,
}

/// A component's own seed, drawn from the run seed (splitmix64 of the seed mixed with the
/// tag). πi keeps the run seed itself; πe and the ICM must not share it: two policies built
/// from one seed start identical, D = 0 ≤ λ everywhere and the selector would never exploit.
pub fn component_seed(run_seed: u64, tag: &str) -> u64 {
    let mut z = tag.bytes().fold(run_seed ^ 0x9e37_79b9_7f4a_7c15, |h, b| (h ^ b as u64).wrapping_mul(0x100_0000_01b3));
    z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
    z ^ (z >> 31)
}

/// Figures of one policy's update.
#[derive(Debug, Clone, Copy, Default, Serialize)]
pub struct PolicyStats {
    /// `None` when the policy had no samples to learn from (`policy_data = "own"`).
    pub ppo: Option<PpoStats>,
    /// Mean closed-form KL(π_old ‖ π_new) over the states it trained on: how far the update
    /// moved the policy (the PPO ratio's approx KL is against the behaviour policy instead,
    /// which for steps the other policy chose measures the selection, not the update).
    pub kl_to_old: f64,
    pub std_mean: f64,
    pub samples: usize,
}

/// Figures of one update, for metrics.
#[derive(Debug, Clone, Default, Serialize)]
pub struct UpdateStats {
    pub batch_steps: usize,
    pub policy_lag_mean: f64,
    pub learning_rate: f32,
    pub reward_raw_mean: f64,
    pub reward_scaled_mean: f64,
    pub exploit: PolicyStats,
    pub explore: Option<PolicyStats>,
    pub icm: Option<IcmStats>,
    pub intrinsic_raw_mean: f64,
    pub intrinsic_scaled_mean: f64,
    pub icm_feature_rms: f64,
    pub gail: Option<GailStats>,
    pub gail_raw_mean: f64,
    pub gail_scaled_mean: f64,
    pub selector: SelectorStats,
    /// Share of version-v steps whose recorded choice differs from the learner's own.
    pub selector_mismatch: Option<f64>,
    /// Seconds per stage, in order.
    pub timings: Vec<(&'static str, f64)>,
}

impl UpdateStats {
    /// Named scalars for metrics.jsonl and TensorBoard (component prefixes as CleanRL's).
    pub fn scalars(&self) -> Vec<(String, f64)> {
        let mut out: Vec<(String, f64)> = vec![
            ("charts/learning_rate".into(), self.learning_rate as f64),
            ("charts/policy_lag".into(), self.policy_lag_mean),
            ("charts/reward_raw_mean".into(), self.reward_raw_mean),
            ("charts/reward_scaled_mean".into(), self.reward_scaled_mean),
            ("selector/exploit_share".into(), self.selector.exploit_share),
        ];
        for (name, p) in [("exploit", Some(&self.exploit)), ("explore", self.explore.as_ref())] {
            let Some(p) = p else { continue };
            out.push((format!("{name}/kl_to_old"), p.kl_to_old));
            out.push((format!("{name}/std"), p.std_mean));
            out.push((format!("{name}/samples"), p.samples as f64));
            if let Some(s) = &p.ppo {
                for (k, x) in [
                    ("policy_loss", s.policy_loss),
                    ("value_loss", s.value_loss),
                    ("entropy", s.entropy),
                    ("approx_kl", s.approx_kl),
                    ("clipfrac", s.clip_frac),
                    ("explained_variance", s.explained_variance),
                    ("grad_norm", s.grad_norm),
                ] {
                    out.push((format!("{name}/{k}"), x));
                }
            }
        }
        if let Some(i) = &self.icm {
            out.push(("icm/forward_loss".into(), i.forward_loss));
            out.push(("icm/inverse_loss".into(), i.inverse_loss));
            out.push(("icm/grad_norm".into(), i.grad_norm));
            out.push(("icm/feature_rms".into(), self.icm_feature_rms));
            out.push(("icm/reward_raw_mean".into(), self.intrinsic_raw_mean));
            out.push(("icm/reward_scaled_mean".into(), self.intrinsic_scaled_mean));
            let s = &self.selector;
            for (k, x) in [("kl_mean", s.kl_mean), ("kl_p10", s.kl_p10), ("kl_p50", s.kl_p50), ("kl_p90", s.kl_p90)] {
                out.push((format!("selector/{k}"), x));
            }
        }
        if let Some(g) = &self.gail {
            for (k, x) in [
                ("loss", g.loss),
                ("expert_accuracy", g.expert_accuracy),
                ("agent_accuracy", g.agent_accuracy),
                ("expert_d", g.expert_d),
                ("agent_d", g.agent_d),
                ("grad_norm", g.grad_norm),
                ("reward_raw_mean", self.gail_raw_mean),
                ("reward_scaled_mean", self.gail_scaled_mean),
            ] {
                out.push((format!("gail/{k}"), x));
            }
        }
        if let Some(m) = self.selector_mismatch {
            out.push(("selector/mismatch".into(), m));
        }
        out.extend(self.timings.iter().map(|(k, t)| (format!("time/update/{k}"), *t)));
        out
    }
}

pub struct Algo {
    pub method: Method,
    pub spaces: Spaces,
    pub exploit: PpoLearner,
    /// πe and the ICM: present for M2 and M3.
    pub explore: Option<PpoLearner>,
    pub icm: Option<Icm>,
    /// The discriminator and its demonstrations: present for M3.
    pub gail: Option<Imitation>,
    pub obs_norm: ObsNormalizer,
    pub extrinsic_scalers: Scalers,
    pub intrinsic_scalers: Scalers,
    pub gail_scalers: Scalers,
    pub lambda: f32,
    pub policy_data: PolicyData,
    env_weight: f32,
    gail_weight: f32,
    normalize_reward: bool,
}

/// M3's discriminator with the demonstrations it learns from.
pub struct Imitation {
    pub gail: Gail,
    pub demos: Demos,
    /// The demonstrations' actions as the discriminator sees every action: clipped, in [−1, 1].
    expert_actions: Vec<f32>,
}

/// Times the stages of one update.
struct Stages(Vec<(&'static str, f64)>, Instant);

impl Stages {
    fn done(&mut self, name: &'static str) {
        let now = Instant::now();
        self.0.push((name, now.duration_since(self.1).as_secs_f64()));
        self.1 = now;
    }
}

impl Algo {
    pub fn new(cfg: &Config, spaces: Spaces) -> Result<Algo> {
        let (d, a, seed) = (spaces.obs_dim, spaces.act_dim, cfg.run.seed);
        let exploit = PpoLearner::new(d, a, cfg.ppo.clone(), seed).context("building πi")?;
        let (explore, icm) = if cfg.run.method == Method::M1 {
            (None, None)
        } else {
            let pe = PpoLearner::new(d, a, cfg.ppo.clone(), component_seed(seed, "explore")).context("building πe")?;
            let icm = Icm::new(d, a, cfg.icm.clone(), component_seed(seed, "icm")).context("building the ICM")?;
            (Some(pe), Some(icm))
        };
        let gail = if cfg.run.method == Method::M3 {
            let path = cfg.gail.demos.as_deref().context("method M3 needs gail.demos")?;
            let demos = Demos::load(path, Some(&spaces.env_id))?;
            demos.check_dims(d, a)?;
            let gail = Gail::new(d, a, cfg.gail.clone(), component_seed(seed, "gail")).context("building the discriminator")?;
            let expert_actions = unit_actions(&demos.actions, &spaces);
            Some(Imitation { gail, demos, expert_actions })
        } else {
            None
        };
        Ok(Algo {
            method: cfg.run.method,
            obs_norm: ObsNormalizer::new(d),
            spaces,
            exploit,
            explore,
            icm,
            gail,
            extrinsic_scalers: Scalers::new(),
            intrinsic_scalers: Scalers::new(),
            gail_scalers: Scalers::new(),
            env_weight: cfg.reward.env_weight,
            gail_weight: cfg.reward.gail_weight,
            normalize_reward: cfg.reward.normalize,
            lambda: cfg.selector.lambda,
            policy_data: cfg.selector.policy_data,
        })
    }

    /// One iteration on `batch` (collected under version `version`). `progress` ∈ [0, 1) is the
    /// share of iterations already done, for linear LR annealing.
    pub fn update(&mut self, batch: &Batch, version: u64, progress: f64) -> Result<UpdateStats> {
        let (n, d) = (batch.len(), self.spaces.obs_dim);
        anyhow::ensure!(n > 0, "empty batch");
        let mut stages = Stages(Vec::new(), Instant::now());
        let mut obs = vec![0f32; n * d];
        let mut next_obs = vec![0f32; n * d];
        self.obs_norm.normalize(&batch.obs, &mut obs)?;
        self.obs_norm.normalize(&batch.next_obs, &mut next_obs)?;
        stages.done("normalise");

        let mut stats = UpdateStats {
            batch_steps: n,
            policy_lag_mean: batch.total_lag as f64 / batch.segments.len().max(1) as f64,
            reward_raw_mean: mean(&batch.rewards),
            selector: SelectorStats::of(&batch.kl, &batch.selected),
            ..UpdateStats::default()
        };
        let actions = unit_actions(&batch.actions, &self.spaces);
        let mut intrinsic = None;
        if let Some(icm) = self.icm.as_mut() {
            let b = IcmBatch { obs: &obs, next_obs: &next_obs, actions: &actions };
            stats.icm = Some(icm.train(&b).context("ICM update")?);
            let r = icm.rewards(&b).context("ICM rewards")?;
            stats.intrinsic_raw_mean = mean(&r);
            stats.icm_feature_rms = icm.feature_rms();
            intrinsic = Some(r);
            stages.done("icm");
        }
        let mut imitation = None;
        if let Some(Imitation { gail, demos, expert_actions }) = self.gail.as_mut() {
            let pairs = Pairs { obs: &obs, actions: &actions };
            let norm = &self.obs_norm;
            let normalize = |raw: &[f32], out: &mut [f32]| -> Result<()> { Ok(norm.normalize(raw, out)?) };
            stats.gail = Some(gail.train(&pairs, &demos.obs, expert_actions, &normalize).context("GAIL update")?);
            let r = gail.rewards(&pairs).context("GAIL rewards")?;
            stats.gail_raw_mean = mean(&r);
            imitation = Some(r);
            stages.done("gail");
        }

        let gamma = self.exploit.cfg.gamma as f64;
        let mut extrinsic: Vec<f32> = batch.rewards.iter().map(|r| r * self.env_weight).collect();
        if self.normalize_reward {
            reward::scale(&mut self.extrinsic_scalers, &mut extrinsic, batch, gamma)?;
        }
        if let (Some(mut g), Some(im)) = (imitation, self.gail.as_ref()) {
            if im.gail.cfg.normalize_reward {
                reward::scale(&mut self.gail_scalers, &mut g, batch, gamma)?;
            }
            stats.gail_scaled_mean = mean(&g);
            extrinsic.iter_mut().zip(&g).for_each(|(x, g)| *x += self.gail_weight * g);
        }
        stats.reward_scaled_mean = mean(&extrinsic);
        if let (Some(r), Some(icm)) = (intrinsic.as_mut(), self.icm.as_ref()) {
            if icm.cfg.normalize_reward {
                reward::scale(&mut self.intrinsic_scalers, r, batch, gamma)?;
            }
            stats.intrinsic_scaled_mean = mean(r);
        }
        stages.done("rewards");

        if let Some(pe) = &self.explore {
            stats.selector_mismatch = self.selector_mismatch(&pe.ac, batch, &obs, version)?;
            stages.done("selector");
        }

        let cfg = &self.exploit.cfg;
        let lr = if cfg.anneal_lr { ((1.0 - progress) * cfg.learning_rate as f64) as f32 } else { cfg.learning_rate };
        stats.learning_rate = lr;
        let own = self.policy_data == PolicyData::Own;
        let exploit = &mut self.exploit;
        let mut train_exploit = || {
            train_policy(exploit, &obs, &next_obs, &extrinsic, batch, own.then_some(EXPLOIT), lr).context("PPO update of πi")
        };
        match (self.explore.as_mut(), intrinsic.as_ref()) {
            (Some(pe), Some(r)) => {
                // πi and πe learn from the same read-only batch into disjoint models: one thread
                // each. In sync mode the actors wait for the weights, so both cores are free.
                let (pi, pe) = std::thread::scope(|scope| {
                    let other = scope.spawn(|| {
                        train_policy(pe, &obs, &next_obs, r, batch, own.then_some(EXPLORE), lr).context("PPO update of πe")
                    });
                    (train_exploit(), other.join())
                });
                stats.exploit = pi?;
                stats.explore = Some(pe.map_err(|_| anyhow::anyhow!("the πe update thread panicked"))??);
                stages.done("policies");
            }
            _ => {
                stats.exploit = train_exploit()?;
                stages.done("exploit");
            }
        }
        self.obs_norm.update(&batch.obs)?;
        stages.done("obs_stats");
        stats.timings = stages.0;
        Ok(stats)
    }

    /// Share of the steps made by version `version` (whose policies the learner still holds)
    /// where the actor's recorded choice differs from the learner's own selector. Near-zero
    /// in a healthy run: float rounding can flip a state whose D sits at λ.
    fn selector_mismatch(&self, pe: &ActorCritic, batch: &Batch, obs: &[f32], version: u64) -> Result<Option<f64>> {
        let d = self.spaces.obs_dim;
        let (mut checked, mut differ) = (0usize, 0usize);
        let mut work = MlpWork::default();
        for s in batch.segments.iter().filter(|s| s.version == version) {
            let rows = s.start..s.start + s.t * s.k;
            let kl = selector::divergences(&self.exploit.ac, pe, &obs[rows.start * d..rows.end * d], rows.len(), &mut work)?;
            differ += kl.iter().zip(&batch.selected[rows.clone()]).filter(|(&k, &sel)| selector::choose(k, self.lambda) != sel).count();
            checked += rows.len();
        }
        Ok((checked > 0).then(|| differ as f64 / checked as f64))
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
            explore: self.explore.as_ref().map(|pe| policy_params(&pe.ac)),
        }
    }
}

/// Actions as the env executed them (clipped to its bounds; the wire carries them as sampled),
/// mapped to [−1, 1] so the ICM's inverse loss and the discriminator weigh every action
/// dimension alike.
fn unit_actions(actions: &[f32], spaces: &Spaces) -> Vec<f32> {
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

/// V(s), V(s'), GAE per chunk, then PPO on all rows or on the rows `only` chose.
fn train_policy(
    learner: &mut PpoLearner,
    obs: &[f32],
    next_obs: &[f32],
    rewards: &[f32],
    batch: &Batch,
    only: Option<u8>,
    lr: f32,
) -> Result<PolicyStats> {
    let n = batch.len();
    let values = learner.values(obs, n)?;
    let next_values = learner.values(next_obs, n)?;
    let (gamma, lam) = (learner.cfg.gamma, learner.cfg.gae_lambda);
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
        return Ok(PolicyStats { ppo: None, kl_to_old: 0.0, std_mean, samples: 0 });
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
        behavior_logp: &pick(&batch.behavior_logp, 1),
        advantages: &pick(&advantages, 1),
        returns: &pick(&returns, 1),
        old_values: &pick(&values, 1),
    })?;
    let new_mu = learner.ac.policy_mean(&sub_obs, m, &mut work)?;
    let kl_to_old = (0..m)
        .map(|i| dist::kl(&old_mu[i * a..(i + 1) * a], &old_log_std, &new_mu[i * a..(i + 1) * a], &learner.ac.log_std))
        .sum::<f64>()
        / m as f64;
    let std_mean = learner.ac.log_std.iter().map(|l| (*l as f64).exp()).sum::<f64>() / a as f64;
    Ok(PolicyStats { ppo: Some(ppo), kl_to_old, std_mean, samples: m })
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
    //! selector's KL and its choices at a λ inside the case's range of D. `tests/test_policy_golden.py` recomputes it with the actor's numpy code.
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
        // λ between two of the case's D values, far from both (no float rounding can flip a
        // choice), so the selector's choices are part of the case.
        let mut sorted = kl.clone();
        sorted.sort_by(f64::total_cmp);
        let lambda = (0.5 * (sorted[N / 2 - 1] + sorted[N / 2])) as f32;
        let selected: Vec<u8> = kl.iter().map(|&d| crate::selector::choose(d, lambda)).collect();
        json!({
            "about": "Policy inference case written by learner/src/algo/mod.rs (tests), checked by tests/test_policy_golden.py",
            "n": N, "obs_dim": OBS, "act_dim": ACT,
            "exploit": policy_params(&pi_i),
            "explore": policy_params(&pi_e),
            "obs_norm": {
                "mean": norm.rms.mean.iter().map(|&m| m as f32).collect::<Vec<_>>(),
                "var": norm.rms.var.iter().map(|&v| v as f32).collect::<Vec<_>>(),
                "eps": norm.eps as f32, "clip": norm.clip
            },
            "obs_raw": obs_raw, "actions": actions, "lambda": lambda,
            "expected": { "obs": obs, "mean_i": mean_i, "mean_e": mean_e, "logp_i": logp_i, "logp_e": logp_e, "kl": kl, "selected": selected }
        })
    }

    #[test]
    fn golden_actor_policy_case() {
        // Through text once, so both sides hold what a JSON reader sees.
        let fresh: Value = serde_json::from_str(&case().to_string()).unwrap();
        crate::golden::check_or_regenerate("actor_policy_case.json", &fresh);
    }
}
