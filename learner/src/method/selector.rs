//! The Policy Selector (paper Eq. 2; docs/design.md §2): for a state s,
//! ```text
//! D = KL(πi(·|s) ‖ πe(·|s))        (closed form for diagonal Gaussians, dist::kl)
//! D > λ  → act with πi (exploit)   otherwise → act with πe (explore)
//! ```
//! The actors run the same formula in numpy (actor-py/valex/policy.py) to choose every action;
//! the learner runs it for metrics, for checking what the actors recorded, and for policy
//! snapshots. The golden case in `algo::tests` pins both sides to the same choices.

use serde::Serialize;

use crate::method::ppo::ActorCritic;
use crate::nn::{MlpError, MlpWork};
use crate::rl::dist;

/// Selector codes as the wire carries them (`Rollout.selected`).
pub const EXPLOIT: u8 = 0;
pub const EXPLORE: u8 = 1;

/// The choice for one state's divergence.
#[inline]
pub fn choose(d: f64, lambda: f32) -> u8 {
    if d > lambda as f64 {
        EXPLOIT
    } else {
        EXPLORE
    }
}

/// D for every row of `obs (n, obs_dim)` (already normalised).
pub fn divergences(
    pi: &ActorCritic,
    pe: &ActorCritic,
    obs: &[f32],
    n: usize,
    work: &mut MlpWork,
) -> Result<Vec<f64>, MlpError> {
    let a = pi.act_dim();
    let mu_i = pi.policy_mean(obs, n, work)?.to_vec();
    let mu_e = pe.policy_mean(obs, n, work)?;
    Ok((0..n)
        .map(|r| dist::kl(&mu_i[r * a..(r + 1) * a], &pi.log_std, &mu_e[r * a..(r + 1) * a], &pe.log_std))
        .collect())
}

/// What one batch's selections looked like: the paper's Fig. 1 ratio and the spread of D.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize)]
pub struct SelectorStats {
    pub exploit_share: f64,
    pub kl_mean: f64,
    pub kl_p10: f64,
    pub kl_p50: f64,
    pub kl_p90: f64,
}

impl SelectorStats {
    /// From the per-step D and choices the actors recorded.
    pub fn of(kl: &[f32], selected: &[u8]) -> SelectorStats {
        if kl.is_empty() {
            return SelectorStats::default();
        }
        let mut sorted: Vec<f32> = kl.to_vec();
        sorted.sort_by(f32::total_cmp);
        let q = |p: f64| sorted[((sorted.len() - 1) as f64 * p).round() as usize] as f64;
        SelectorStats {
            exploit_share: selected.iter().filter(|&&s| s == EXPLOIT).count() as f64 / selected.len().max(1) as f64,
            kl_mean: kl.iter().map(|&x| x as f64).sum::<f64>() / kl.len() as f64,
            kl_p10: q(0.1),
            kl_p50: q(0.5),
            kl_p90: q(0.9),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    fn obs(n: usize, d: usize) -> Vec<f32> {
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        (0..n * d).map(|_| rng.random_range(-2.0f32..2.0)).collect()
    }

    #[test]
    fn identical_policies_never_exploit() {
        let pi = ActorCritic::new(5, 2, &[16], 11).unwrap();
        let d = divergences(&pi, &pi.clone(), &obs(64, 5), 64, &mut MlpWork::default()).unwrap();
        assert!(d.iter().all(|&x| x == 0.0), "KL(π‖π) = 0");
        assert!(d.iter().all(|&x| choose(x, 0.0) == EXPLORE), "D = 0 ≤ λ for every λ ≥ 0");
    }

    #[test]
    fn both_sides_of_lambda() {
        let pi = ActorCritic::new(5, 2, &[16], 11).unwrap();
        let mut pe = ActorCritic::new(5, 2, &[16], 12).unwrap();
        pe.log_std = vec![0.7, -0.4];
        let d = divergences(&pi, &pe, &obs(64, 5), 64, &mut MlpWork::default()).unwrap();
        let (lo, hi) = d.iter().fold((f64::MAX, 0.0f64), |(l, h), &x| (l.min(x), h.max(x)));
        assert!(lo > 0.0 && hi > lo);
        assert!(d.iter().all(|&x| choose(x, (lo * 0.5) as f32) == EXPLOIT), "λ below every D: always exploit");
        assert!(d.iter().all(|&x| choose(x, (hi * 2.0) as f32) == EXPLORE), "λ above every D: always explore");
        // Exactly at λ the selector explores (D > λ is strict).
        assert_eq!(choose(0.25, 0.25), EXPLORE);
        assert_eq!(choose(0.2500001, 0.25), EXPLOIT);
    }

    #[test]
    fn stats_of_a_batch() {
        let kl: Vec<f32> = (0..=100).map(|i| i as f32 / 100.0).collect();
        let sel: Vec<u8> = kl.iter().map(|&d| choose(d as f64, 0.5)).collect();
        let s = SelectorStats::of(&kl, &sel);
        assert!((s.exploit_share - 50.0 / 101.0).abs() < 1e-9, "{s:?}");
        assert!(
            (s.kl_mean - 0.5).abs() < 1e-6 && (s.kl_p10 - 0.1).abs() < 1e-6 && (s.kl_p90 - 0.9).abs() < 1e-6,
            "{s:?}"
        );
        assert_eq!(SelectorStats::of(&[], &[]), SelectorStats::default());
    }
}
