//! Adaptive λ (`selector.target_exploit_share`): the (1 − share)-quantile of D = KL(πi ‖ πe)
//! over the batch's states, normalised with the statistics the next weights ship, under the
//! updated policies.

use anyhow::Result;

use super::Algo;
use crate::method::ppo::ActorCritic;
use crate::method::selector;
use crate::nn::MlpWork;
use crate::rl::batch::Batch;
use crate::rl::normalize::ObsNormalizer;

/// The πi half of the quantile's input: the batch's states under the next weights' statistics
/// and the updated πi's means on them. The πi thread computes it once its PPO update is done,
/// while the πe thread (ICM, then PPO) is still busy, so only πe's half is left afterwards.
pub(super) struct NextStates {
    obs: Vec<f32>,
    mu_i: Vec<f32>,
}

impl NextStates {
    /// `norm` as it stands before this batch is folded in (the fold happens here, on a copy).
    pub(super) fn of(pi: &ActorCritic, norm: &ObsNormalizer, batch: &Batch) -> Result<NextStates> {
        let mut next = norm.clone();
        next.update(&batch.obs)?;
        let mut obs = vec![0f32; batch.obs.len()];
        next.normalize(&batch.obs, &mut obs)?;
        let mu_i = pi.policy_mean(&obs, batch.len(), &mut MlpWork::default())?.to_vec();
        Ok(NextStates { obs, mu_i })
    }
}

impl Algo {
    /// λ for the next weights from `next` (computed with πi as updated), or `None` without πe.
    pub(super) fn adapt_lambda(&self, next: &NextStates, share: f64) -> Result<Option<f32>> {
        let Some(pe) = &self.explore else { return Ok(None) };
        let n = next.mu_i.len() / self.spaces.act_dim;
        let mut d =
            selector::divergences_from(&next.mu_i, &self.exploit.ac, &pe.ac, &next.obs, n, &mut MlpWork::default())?;
        d.sort_by(f64::total_cmp);
        let lambda = d[((n - 1) as f64 * (1.0 - share)).round() as usize] as f32;
        // A non-finite λ would make every actor refuse the next weights.
        anyhow::ensure!(lambda.is_finite(), "adaptive λ: D = KL(πi ‖ πe) is not finite on this batch");
        Ok(Some(lambda))
    }
}
