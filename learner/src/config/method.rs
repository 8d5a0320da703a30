//! The algorithm's hyperparameters: PPO, the reward streams, the selector, πe's objective, the
//! ICM and the discriminator (`[ppo]`, `[reward]`, `[selector]`, `[explore]`, `[sil]`,
//! `[icm]`, `[gail]`; `[improving]` in `improving.rs`). The range checks of the selector, πe's
//! objective and self-imitation are here, the others in
//! [`super::Config::validate`].

use anyhow::{bail, Result};
use serde::{Deserialize, Serialize};

use super::Intrinsic;

#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RewardConfig {
    /// w_env: weight of the environment reward in πi's stream.
    pub env_weight: f32,
    /// w_gail: weight of the (scaled) GAIL reward in πi's stream (M3).
    pub gail_weight: f32,
    /// Scale each stream by the running std of its discounted return, clip ±10 (NormalizeReward).
    pub normalize: bool,
}

impl Default for RewardConfig {
    fn default() -> Self {
        RewardConfig { env_weight: 1.0, gail_weight: 1.0, normalize: true }
    }
}

/// Which steps each policy's PPO update learns from (M2, M3).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum PolicyData {
    /// Every step, weighted by π_new(a|s) / exp(behaviour log-prob), dual-clipped.
    All,
    /// Only the steps the policy itself chose: no PPO gradient from the other policy's actions.
    Own,
}

/// How each policy's advantages and value targets treat the steps the other one chose (M2, M3).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum OffPolicy {
    /// GAE over the whole trajectory, whoever acted (the paper's): V learns the mixture's value.
    Gae,
    /// V-trace (Espeholt et al. 2018, ρ̄ = c̄ = 1): each step's TD error and the trace through it
    /// weighted by min(1, π(a|s)/μ(a|s)) under the policy before its update, so V learns the
    /// policy's own value and the other policy's stretches add little to its advantages.
    Vtrace,
    /// V-trace targets, and PPO's ratio taken against the policy before its update instead of
    /// against μ (the importance weight min(1, π_old/μ) is in the V-trace advantages already),
    /// as APPO does (Espeholt et al. 2018; Queeney et al. 2021, GePPO). Against μ, a step the
    /// other policy chose starts far below 1 − ε: the clip then drops the gradient of every
    /// negative advantage and keeps that of positive ones, which pull π toward the other
    /// policy's actions and widen σ. Against π_old the trust region is centred where π is.
    #[serde(rename = "vtrace_clip_old")]
    VtraceClipOld,
}

/// What the explore-when-stuck test reads on πi's steps (`selector.stuck_share`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum StuckSignal {
    /// The environment's reward.
    Env,
    /// πi's whole extrinsic reward before scaling, w_env·r_env + w_gail·r_gail, so that M3's πi,
    /// which earns no env reward before its first success, is not stuck from the start. The
    /// GAIL logit's mean falls as the discriminator learns, whatever πi does, so on the one-car
    /// roundabout this read stuck on 72 % of the iterations (lab/m2-rounds.md).
    /// Without GAIL the same test as `env`.
    Extrinsic,
}

#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SelectorConfig {
    /// λ: exploit when KL(πi ‖ πe) > λ (M2, M3). D sums over action dimensions and grows as
    /// the policies' σ shrink; on MountainCarContinuous (one dimension) λ = 0.5 was never
    /// reached and 0.1 explored too much, 0.01 worked.
    pub lambda: f32,
    /// Adaptive λ (off when absent): after every update, λ becomes the (1 − share)-quantile of
    /// D over the batch's states under the updated policies, so the next batch exploits on
    /// about this share of its steps whatever scale D has. `lambda` is then only the first
    /// batch's λ. A fixed λ is fragile: once σ shrinks, D > λ everywhere and πe never acts again.
    pub target_exploit_share: Option<f64>,
    /// Explore when stuck (off when absent; needs `target_exploit_share`): the share λ aims at
    /// is this while πi's reward per own step over the last `patience` iterations is no higher
    /// than over the `patience` before, and `target_exploit_share` otherwise (`method/share.rs`).
    pub stuck_share: Option<f64>,
    /// Iterations in each of the stuck test's two windows.
    pub patience: u64,
    pub stuck_signal: StuckSignal,
    /// Steps a choice holds once made (0 = the rest of the episode). 1 is the paper's per-step
    /// rule; there πe acts only on states where it agrees with πi within λ, so it can never
    /// drive a route πi would not (lab/m2-rounds.md). Held for N steps, πe's choice runs its
    /// own course, as an option does (temporally extended exploration: Dabney et al. 2021,
    /// ε z-greedy).
    pub segment: u32,
    pub policy_data: PolicyData,
    pub off_policy: OffPolicy,
    /// Algorithm 1's stop: end training once the exploit share has stayed at least this for
    /// `stop_iterations` iterations in a row (off when absent).
    pub stop_exploit_share: Option<f64>,
    pub stop_iterations: u64,
}

impl Default for SelectorConfig {
    fn default() -> Self {
        SelectorConfig {
            lambda: 0.01,
            target_exploit_share: None,
            stuck_share: None,
            patience: 10,
            stuck_signal: StuckSignal::Env,
            segment: 1,
            policy_data: PolicyData::All,
            off_policy: OffPolicy::Gae,
            stop_exploit_share: None,
            stop_iterations: 10,
        }
    }
}

/// More iterations than any run has: the stuck test's windows would never fill.
pub(super) const MAX_PATIENCE: u64 = 100_000;

impl SelectorConfig {
    pub fn validate(&self) -> Result<()> {
        if !self.lambda.is_finite() || self.lambda < 0.0 {
            bail!("selector.lambda must be a non-negative number");
        }
        if let Some(x) = self.target_exploit_share {
            if !(x > 0.0 && x < 1.0) {
                bail!("selector.target_exploit_share must lie strictly between 0 and 1, not {x}");
            }
        }
        if let Some(x) = self.stuck_share {
            let Some(improving) = self.target_exploit_share else {
                bail!("selector.stuck_share needs selector.target_exploit_share (the share while πi improves)");
            };
            if !(x > 0.0 && x < improving) {
                bail!("selector.stuck_share must lie above 0 and below selector.target_exploit_share ({improving}), not {x}");
            }
            if !(1..=MAX_PATIENCE).contains(&self.patience) {
                bail!("selector.patience must lie in 1..={MAX_PATIENCE} iterations, not {}", self.patience);
            }
        }
        if let Some(x) = self.stop_exploit_share {
            if !(0.0..=1.0).contains(&x) || self.stop_iterations == 0 {
                bail!("selector.stop_exploit_share must lie in [0, 1] and selector.stop_iterations be at least 1");
            }
        }
        Ok(())
    }
}

/// πe's objective beyond the paper's (which is r_i alone, episodic): the defaults are the paper's.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ExploreConfig {
    /// β in πe's advantage A_i + β·A_x, A_x being πi's extrinsic advantage (from Vi): πe keeps
    /// a value head per stream and mixes advantages, not rewards (Burda et al. 2019, RND §2.3).
    pub extrinsic_weight: f32,
    /// false: πe's intrinsic returns run through episode ends (a termination bootstraps from
    /// V_e(s') as a time limit does), so curiosity is not cut short by reaching the goal or by a
    /// crash (RND's non-episodic intrinsic return). true: the paper's episodic returns.
    pub episodic: bool,
    /// πe's PPO epochs per update; absent: `ppo.update_epochs`, as πi's. The ICM trains first and
    /// πe's PPO after it on one thread, beside πi's PPO on the other, so πe's epochs set how long
    /// an M2 update takes on two cores.
    pub update_epochs: Option<usize>,
    /// The model πe's reward r_i comes from: the paper's ICM (`[icm]`) or RND (`[rnd]`).
    pub intrinsic: Intrinsic,
}

impl Default for ExploreConfig {
    fn default() -> Self {
        ExploreConfig { extrinsic_weight: 0.0, episodic: true, update_epochs: None, intrinsic: Intrinsic::Icm }
    }
}

impl ExploreConfig {
    pub fn validate(&self) -> Result<()> {
        let b = self.extrinsic_weight;
        if !(b.is_finite() && b >= 0.0) {
            bail!("explore.extrinsic_weight must be a non-negative number, not {b}");
        }
        if self.update_epochs == Some(0) {
            bail!("explore.update_epochs must be at least 1 (or absent: ppo.update_epochs)");
        }
        Ok(())
    }
}

/// Self-imitation of πi's own best steps (`[sil]`, any method; off by default): the equations
/// and the buffer are in `method/sil.rs`. Defaults other than `weight` follow Oh et al. 2018
/// (β = 0.01, 10⁵ steps), with PPO-sized minibatches.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SilConfig {
    /// w: weight of the self-imitation loss; 0 turns it off.
    pub weight: f32,
    /// β: weight of its value term ½ max(R − V, 0)².
    pub value_coef: f32,
    /// Steps the replay buffer keeps (oldest out first).
    pub capacity: usize,
    /// Minibatches (Adam steps) of self-imitation after every PPO update of πi.
    pub updates: usize,
    pub minibatch_size: usize,
    /// false: imitation moves πi's mean only, not its σ. The buffer holds πe's steps too, and
    /// −log π(a|s) of an action far from πi's mean widens σ toward πe's spread. Alone it did
    /// not narrow σ (PPO's clip on πe's steps widens it too: `selector.off_policy`); with both
    /// closed σ fell from ~1 to ~0.5 on Hopper (lab/m2-rounds.md).
    pub learn_std: bool,
}

impl Default for SilConfig {
    fn default() -> Self {
        SilConfig {
            weight: 0.0,
            value_coef: 0.01,
            capacity: 100_000,
            updates: 32,
            minibatch_size: 256,
            learn_std: true,
        }
    }
}

impl SilConfig {
    pub fn enabled(&self) -> bool {
        self.weight > 0.0
    }

    pub fn validate(&self) -> Result<()> {
        let (w, b) = (self.weight, self.value_coef);
        if !(w.is_finite() && w >= 0.0 && b.is_finite() && b >= 0.0) {
            bail!("sil.weight and sil.value_coef must be non-negative numbers, not {w} and {b}");
        }
        if self.enabled() && (self.capacity == 0 || self.updates == 0 || self.minibatch_size == 0) {
            bail!("sil.capacity, sil.updates and sil.minibatch_size must be at least 1 when sil.weight > 0");
        }
        Ok(())
    }
}

/// PPO hyperparameters; defaults are CleanRL `ppo_continuous_action.py`.
///
/// Minibatching follows CleanRL: `num_minibatches` (32) fixes how many minibatches an epoch
/// has, and the minibatch size is `batch / num_minibatches` (64 for CleanRL's 1 env × 2048
/// steps). The runner owns the rollout size and the LR schedule
/// (`lr = (1 − (iteration − 1)/num_iterations) · learning_rate` when `anneal_lr`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct PpoConfig {
    pub learning_rate: f32,
    pub anneal_lr: bool,
    pub gamma: f32,
    pub gae_lambda: f32,
    pub update_epochs: usize,
    pub num_minibatches: usize,
    pub norm_adv: bool,
    /// ε of the surrogate and of value clipping.
    pub clip_coef: f32,
    /// c of dual-clip (docs/design.md §2); `None` disables it.
    pub dual_clip: Option<f32>,
    pub clip_vloss: bool,
    pub ent_coef: f32,
    pub vf_coef: f32,
    pub max_grad_norm: f32,
    /// Stop the epochs early once the last minibatch's approx KL exceeds this.
    pub target_kl: Option<f32>,
    pub adam_eps: f32,
    /// Hidden layer sizes of both the policy and the value MLP (tanh).
    pub hidden: Vec<usize>,
    /// log σ at initialisation, every action dimension (CleanRL: 0, σ = 1 on actions scaled to
    /// [−1, 1] — wide for tasks that need fine control, such as steering).
    pub init_log_std: f32,
}

impl Default for PpoConfig {
    fn default() -> Self {
        PpoConfig {
            learning_rate: 3e-4,
            anneal_lr: true,
            gamma: 0.99,
            gae_lambda: 0.95,
            update_epochs: 10,
            num_minibatches: 32,
            norm_adv: true,
            clip_coef: 0.2,
            dual_clip: Some(3.0),
            clip_vloss: true,
            ent_coef: 0.0,
            vf_coef: 0.5,
            max_grad_norm: 0.5,
            target_kl: None,
            adam_eps: 1e-5,
            hidden: vec![64, 64],
            init_log_std: 0.0,
        }
    }
}

/// ICM hyperparameters (`[icm]` in the config).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct IcmConfig {
    /// F, the size of the feature vector φ(s).
    pub feature_dim: usize,
    /// Hidden layers of the encoder.
    pub encoder_hidden: Vec<usize>,
    /// Hidden layers of the forward and inverse models.
    pub model_hidden: Vec<usize>,
    /// β: weight of the forward loss against the inverse loss (Pathak et al.: 0.2).
    pub beta: f32,
    /// η: scale of the intrinsic reward.
    pub eta: f32,
    pub learning_rate: f32,
    /// Passes over each fresh batch.
    pub epochs: usize,
    pub minibatch_size: usize,
    pub max_grad_norm: f32,
    /// Let the forward loss train the encoder through its target φ(s') too.
    pub forward_target_grad: bool,
    /// Scale the intrinsic stream by the running std of its discounted return (clip ±10).
    pub normalize_reward: bool,
}

impl Default for IcmConfig {
    fn default() -> Self {
        IcmConfig {
            feature_dim: 32,
            encoder_hidden: vec![64],
            model_hidden: vec![64],
            beta: 0.2,
            eta: 1.0,
            learning_rate: 1e-3,
            epochs: 3,
            minibatch_size: 256,
            max_grad_norm: 1.0,
            forward_target_grad: false,
            normalize_reward: true,
        }
    }
}

/// GAIL hyperparameters (`[gail]` in the config); the reward weight is `reward.gail_weight`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct GailConfig {
    /// The demonstrations (`.npz` from `valex record-expert`); required for M3.
    pub demos: Option<std::path::PathBuf>,
    pub hidden: Vec<usize>,
    pub learning_rate: f32,
    /// Passes over each fresh batch.
    pub epochs: usize,
    /// Agent pairs per minibatch; as many expert pairs join them.
    pub minibatch_size: usize,
    pub max_grad_norm: f32,
    /// Scale the GAIL stream by the running std of its discounted return (clip ±10) before
    /// it is weighted into πi's reward.
    pub normalize_reward: bool,
    pub reward: RewardForm,
}

/// Which function of the discriminator's logit πi is paid (see the module docs).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum RewardForm {
    /// −log(1 − D) = softplus(z) ≥ 0.
    Positive,
    /// log D − log(1 − D) = z.
    Logit,
}

impl Default for GailConfig {
    fn default() -> Self {
        GailConfig {
            demos: None,
            hidden: vec![64, 64],
            learning_rate: 3e-4,
            epochs: 1,
            minibatch_size: 256,
            max_grad_norm: 1.0,
            normalize_reward: true,
            reward: RewardForm::Positive,
        }
    }
}
