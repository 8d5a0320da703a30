//! Curiosity as people use it without a second policy (`[bonus]`, the M1 path): the intrinsic
//! reward enters πi's own objective (docs/design.md §2 "Curiosity bonuses"). These are the
//! baselines M2's selector is measured against.
//!
//! ```text
//! icm:  r = r̃_x + c_i·r̃_i, one value head, episodic GAE        (Pathak et al. 2017, Eq. 6)
//! rnd:  A = c_x·A_x + c_i·A_i, A_x from V_x on r̃_x (episodic),
//!       A_i from a second head V_i on r̃_i (non-episodic)       (Burda et al. 2019, §2.3)
//! ```
//! r̃ are each stream scaled by its own return scaler; V_x is πi's value MLP, trained by PPO
//! toward A_x's returns, V_i a [`Critic`] trained beside it toward A_i's.

use anyhow::{Context, Result};

use super::targets::{per_chunk, targets, Targets};
use super::Streams;
use crate::config::{BonusConfig, BonusKind, OffPolicy, PpoConfig};
use crate::method::critic::Critic;
use crate::method::ppo::PpoLearner;
use crate::rl::batch::Batch;

pub(in crate::method) enum Bonus {
    Reward { intrinsic_coef: f32 },
    TwoHeads { critic: Box<Critic>, intrinsic_coef: f32, extrinsic_coef: f32 },
}

/// V_i's regression, left for after the targets: values and returns of the intrinsic stream.
pub(super) struct IntrinsicTargets {
    values: Vec<f32>,
    returns: Vec<f32>,
}

impl Bonus {
    pub(super) fn new(cfg: &BonusConfig, ppo: &PpoConfig, obs_dim: usize, seed: u64) -> Result<Option<Bonus>> {
        Ok(match cfg.kind {
            BonusKind::None => None,
            BonusKind::Icm => Some(Bonus::Reward { intrinsic_coef: cfg.intrinsic_coef }),
            BonusKind::Rnd => Some(Bonus::TwoHeads {
                critic: Box::new(Critic::new(obs_dim, ppo, seed).context("building the intrinsic value head")?),
                intrinsic_coef: cfg.intrinsic_coef,
                extrinsic_coef: cfg.extrinsic_coef(),
            }),
        })
    }

    /// πi's targets with the bonus in them, from the scaled streams r̃_x (`s.extrinsic`) and r̃_i.
    pub(super) fn targets(
        &mut self,
        exploit: &mut PpoLearner,
        s: &Streams<'_>,
        intrinsic: &[f32],
        batch: &Batch,
    ) -> Result<(Targets, Option<IntrinsicTargets>)> {
        match self {
            Bonus::Reward { intrinsic_coef } => {
                let r: Vec<f32> = s.extrinsic.iter().zip(intrinsic).map(|(x, i)| x + *intrinsic_coef * i).collect();
                Ok((targets(exploit, s, &r, batch, true, OffPolicy::Gae).context("GAE of πi")?, None))
            }
            Bonus::TwoHeads { critic, intrinsic_coef, extrinsic_coef } => {
                let mut x = targets(exploit, s, s.extrinsic, batch, true, OffPolicy::Gae).context("GAE of πi")?;
                let n = batch.len();
                let values = critic.values(s.obs, n)?;
                let next_values = critic.values(s.next_obs, n)?;
                let (gamma, lam) = (exploit.cfg.gamma, exploit.cfg.gae_lambda);
                let (adv, returns) = per_chunk(intrinsic, &values, &next_values, None, batch, false, gamma, lam)
                    .context("GAE of the intrinsic stream")?;
                x.advantages.iter_mut().zip(&adv).for_each(|(a, ai)| *a = *extrinsic_coef * *a + *intrinsic_coef * ai);
                Ok((x, Some(IntrinsicTargets { values, returns })))
            }
        }
    }

    /// Trains V_i toward the intrinsic returns (after PPO's own value head has its targets);
    /// returns its value loss. Nothing to do for the one-head bonus.
    pub(super) fn train_critic(&mut self, obs: &[f32], t: Option<IntrinsicTargets>, lr: f32) -> Result<Option<f64>> {
        let (Bonus::TwoHeads { critic, .. }, Some(t)) = (self, t) else { return Ok(None) };
        critic.set_lr(lr);
        Ok(Some(critic.train(obs, &t.returns, &t.values).context("intrinsic value head")?))
    }

    /// V_i, when there is one (checkpoints).
    pub(in crate::method) fn critic(&self) -> Option<&Critic> {
        match self {
            Bonus::TwoHeads { critic, .. } => Some(critic),
            Bonus::Reward { .. } => None,
        }
    }

    pub(in crate::method) fn critic_mut(&mut self) -> Option<&mut Critic> {
        match self {
            Bonus::TwoHeads { critic, .. } => Some(critic),
            Bonus::Reward { .. } => None,
        }
    }
}

#[cfg(test)]
mod tests;
