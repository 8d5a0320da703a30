//! Curiosity as people use it without a second policy (`[bonus]`, the M1 path), and the random
//! network distillation model (`[rnd]`) that both this bonus and πe (`explore.intrinsic`) can
//! draw their intrinsic reward from. The ICM's own settings are `[icm]` (`method.rs`).

use anyhow::{bail, Result};
use serde::{Deserialize, Serialize};

/// Which model computes an intrinsic reward.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Intrinsic {
    /// The ICM's forward error η/2‖φ̂(s') − φ(s')‖² (Pathak et al. 2017; `[icm]`).
    #[default]
    Icm,
    /// Random network distillation's prediction error ‖f̂(s') − f(s')‖²/k (Burda et al. 2019; `[rnd]`).
    Rnd,
}

/// A curiosity bonus on πi's own objective (`[bonus]`; M1 only: there is no πe and no selector).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum BonusKind {
    /// Plain PPO.
    #[default]
    None,
    /// PPO + ICM (Pathak et al. 2017, Eq. 6): one reward r = r̃_x + c_i·r̃_i, one value head,
    /// episodic returns. r̃ are each stream scaled by its own return scaler.
    Icm,
    /// PPO + RND (Burda et al. 2019, §2.3): two value heads, V_x on the episodic extrinsic return
    /// and V_i on the non-episodic intrinsic one, and A = c_x·A_x + c_i·A_i.
    Rnd,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct BonusConfig {
    pub kind: BonusKind,
    /// c_i: the intrinsic term's weight (both papers: 1).
    pub intrinsic_coef: f32,
    /// c_x: the extrinsic advantage's weight under `rnd` (Burda et al.: 2); absent: 2 for `rnd`.
    /// `icm` adds rewards and has no such weight (r̃_x enters with weight 1, as in Pathak et al.).
    pub extrinsic_coef: Option<f32>,
}

impl Default for BonusConfig {
    fn default() -> Self {
        BonusConfig { kind: BonusKind::None, intrinsic_coef: 1.0, extrinsic_coef: None }
    }
}

impl BonusConfig {
    pub fn enabled(&self) -> bool {
        self.kind != BonusKind::None
    }

    /// c_x as the update uses it.
    pub fn extrinsic_coef(&self) -> f32 {
        self.extrinsic_coef.unwrap_or(2.0)
    }

    /// The model behind the bonus, when on.
    pub fn intrinsic(&self) -> Option<Intrinsic> {
        match self.kind {
            BonusKind::None => None,
            BonusKind::Icm => Some(Intrinsic::Icm),
            BonusKind::Rnd => Some(Intrinsic::Rnd),
        }
    }

    pub fn validate(&self, method_is_m1: bool) -> Result<()> {
        let (ci, cx) = (self.intrinsic_coef, self.extrinsic_coef());
        if !(ci.is_finite() && ci >= 0.0 && cx.is_finite() && cx >= 0.0) {
            bail!("bonus.intrinsic_coef and bonus.extrinsic_coef must be non-negative numbers, not {ci} and {cx}");
        }
        if self.enabled() && !method_is_m1 {
            bail!(
                "bonus.kind = {:?} adds curiosity to plain PPO and needs run.method = \"m1\"; M2 and M3 take their \
                 curiosity through πe (explore.intrinsic)",
                self.kind
            );
        }
        if self.extrinsic_coef.is_some() && self.kind != BonusKind::Rnd {
            bail!("bonus.extrinsic_coef weighs the extrinsic advantage of bonus.kind = \"rnd\" only");
        }
        Ok(())
    }
}

/// Random network distillation (`[rnd]`): a fixed random target network f and a predictor f̂
/// trained to match it on the observations seen; the prediction error is high where the agent
/// has rarely been. Defaults follow Burda et al. 2019 (Table 5: learning rate 10⁻⁴, 4 epochs,
/// 25 % of the experience trains the predictor, observations clipped to ±5 after
/// normalisation), with MLPs of this project's sizes in place of the paper's image networks; the
/// predictor is deeper than the target, as there.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RndConfig {
    /// k, the size of f(s).
    pub feature_dim: usize,
    pub target_hidden: Vec<usize>,
    pub predictor_hidden: Vec<usize>,
    pub learning_rate: f32,
    /// Passes over each fresh batch.
    pub epochs: usize,
    pub minibatch_size: usize,
    /// The share of each minibatch's rows the predictor trains on (a Bernoulli mask per row).
    pub update_proportion: f32,
    pub max_grad_norm: f32,
    /// Normalised observations are clipped to ±this before both networks.
    pub obs_clip: f32,
    /// Scale the intrinsic stream by the running std of its discounted return (clip ±10).
    pub normalize_reward: bool,
}

impl Default for RndConfig {
    fn default() -> Self {
        RndConfig {
            feature_dim: 64,
            target_hidden: vec![64, 64],
            predictor_hidden: vec![64, 64, 64],
            learning_rate: 1e-4,
            epochs: 4,
            minibatch_size: 256,
            update_proportion: 0.25,
            max_grad_norm: 1.0,
            obs_clip: 5.0,
            normalize_reward: true,
        }
    }
}

impl RndConfig {
    pub fn validate(&self) -> Result<()> {
        if self.feature_dim == 0 || self.target_hidden.contains(&0) || self.predictor_hidden.contains(&0) {
            bail!("rnd.feature_dim and the rnd hidden layer widths must be positive");
        }
        if !(self.learning_rate.is_finite() && self.learning_rate > 0.0) || self.epochs == 0 || self.minibatch_size == 0
        {
            bail!("rnd.learning_rate must be positive and rnd.epochs, rnd.minibatch_size at least 1");
        }
        if !(self.update_proportion > 0.0 && self.update_proportion <= 1.0) {
            bail!("rnd.update_proportion must lie in (0, 1], not {}", self.update_proportion);
        }
        if !(self.obs_clip.is_finite()
            && self.obs_clip > 0.0
            && self.max_grad_norm.is_finite()
            && self.max_grad_norm > 0.0)
        {
            bail!("rnd.obs_clip and rnd.max_grad_norm must be positive numbers");
        }
        Ok(())
    }
}
