//! The named parts of [`Algo`](super::Algo)'s state that are not models: the running statistics,
//! how the extrinsic reward is mixed, and what the selector's next weights carry.

use valex_protocol::Method;

use crate::config::{Config, StuckSignal};
use crate::method::share::ShareSchedule;
use crate::rl::normalize::ObsNormalizer;
use crate::rl::returns::Scalers;

/// The running statistics of the streams, each folded from the batches it normalised: what a
/// checkpoint must keep for a resumed run to see the numbers the run saw.
#[derive(Debug, Clone)]
pub struct Normalisers {
    /// Observations, as the actors normalise them with the statistics shipped in the weights.
    pub obs: ObsNormalizer,
    /// Per-actor return scalers of the env reward, r_i and r_gail.
    pub extrinsic: Scalers,
    pub intrinsic: Scalers,
    pub gail: Scalers,
}

/// r_x = w_env · r̃_env + w_gail · r̃_gail (`[reward]`), each stream scaled when `normalize`.
#[derive(Debug, Clone, Copy)]
pub struct RewardMix {
    pub env_weight: f32,
    pub gail_weight: f32,
    pub normalize: bool,
}

impl Normalisers {
    pub fn new(obs_dim: usize) -> Normalisers {
        Normalisers {
            obs: ObsNormalizer::new(obs_dim),
            extrinsic: Scalers::new(),
            intrinsic: Scalers::new(),
            gail: Scalers::new(),
        }
    }
}

impl RewardMix {
    pub fn new(cfg: &Config) -> RewardMix {
        RewardMix {
            env_weight: cfg.reward.env_weight,
            gail_weight: cfg.reward.gail_weight,
            normalize: cfg.reward.normalize,
        }
    }
}

/// What the selector's next weights carry, λ and the steps a choice holds, and the rule λ
/// follows: fixed (`selector.lambda`), or after every update the quantile of D that meets
/// `target` exploit share (docs/design.md §2 "Adaptive λ"), `target` itself following
/// πi's progress under `schedule` ("explore when stuck") or `[improving]`.
#[derive(Debug, Clone)]
pub struct Choices {
    pub lambda: f32,
    /// The exploit share λ aims at; absent: λ stays fixed.
    pub target: Option<f64>,
    /// Explore when stuck (`selector.stuck_share`, M2 and M3).
    pub schedule: Option<ShareSchedule>,
    /// What that schedule reads on πi's steps (`selector.stuck_signal`).
    pub stuck_signal: StuckSignal,
    /// Steps a choice holds (`selector.segment`).
    pub segment: u32,
}

impl Choices {
    pub fn new(cfg: &Config) -> Choices {
        let s = &cfg.selector;
        let schedule = match (cfg.run.method, s.target_exploit_share, s.stuck_share) {
            (Method::M2 | Method::M3, Some(improving), Some(stuck)) => {
                Some(ShareSchedule::new(improving, stuck, s.patience))
            }
            _ => None,
        };
        Choices {
            lambda: s.lambda,
            target: s.target_exploit_share,
            schedule,
            stuck_signal: s.stuck_signal,
            segment: s.segment,
        }
    }
}
