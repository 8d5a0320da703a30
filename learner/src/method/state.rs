//! What of an [`Algo`] a resumed run needs, and nothing else: tensor files (models with their
//! Adam state) and [`AlgoState`] (normalisers, return scalers, shuffle generators). The checkpoint
//! writes them; `Algo` alone knows its components, so adding one changes this file, not the
//! checkpoint's.

use std::collections::BTreeMap;

use anyhow::{Context, Result};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use super::Algo;
use crate::method::share::ProgressState;
use crate::rl::normalize::{ObsNormalizer, RewardScaler};

/// A ChaCha8 generator's exact position.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RngState {
    pub seed: [u8; 32],
    pub stream: u64,
    /// u128 as decimal text (JSON numbers stop at 2^53 in most readers).
    pub word_pos: String,
}

impl RngState {
    pub fn of(rng: &ChaCha8Rng) -> RngState {
        RngState { seed: rng.get_seed(), stream: rng.get_stream(), word_pos: rng.get_word_pos().to_string() }
    }

    pub fn restore(&self) -> Result<ChaCha8Rng> {
        let mut rng = ChaCha8Rng::from_seed(self.seed);
        rng.set_stream(self.stream);
        rng.set_word_pos(self.word_pos.parse::<u128>().context("checkpoint RNG word_pos")?);
        Ok(rng)
    }
}

/// The non-tensor state of an [`Algo`]. Its field names are those of a checkpoint's
/// `state.json` since the first checkpoint format, so old checkpoints keep loading.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct AlgoState {
    pub obs_norm: ObsNormalizer,
    /// Return scalers of the extrinsic stream (πi), by actor.
    pub reward_scalers: BTreeMap<String, RewardScaler>,
    /// Return scalers of the intrinsic stream (πe, M2/M3), by actor.
    #[serde(default)]
    pub intrinsic_scalers: BTreeMap<String, RewardScaler>,
    /// Return scalers of the GAIL stream (M3), by actor.
    #[serde(default)]
    pub gail_scalers: BTreeMap<String, RewardScaler>,
    /// Minibatch-shuffle generators of πi, πe, the ICM and the discriminator (which also draws
    /// the demonstration pairs), so a resumed run shuffles as an uninterrupted one.
    #[serde(default)]
    pub exploit_shuffle: Option<RngState>,
    #[serde(default)]
    pub explore_shuffle: Option<RngState>,
    /// The intrinsic reward model's (ICM or RND; the name is the first format's).
    #[serde(default)]
    pub icm_shuffle: Option<RngState>,
    /// PPO + RND's second value head.
    #[serde(default)]
    pub intrinsic_value_shuffle: Option<RngState>,
    #[serde(default)]
    pub gail_shuffle: Option<RngState>,
    /// λ the next weights ship, when adapted (`selector.target_exploit_share`).
    #[serde(default)]
    pub lambda: Option<f32>,
    /// Where the explore-when-stuck schedule stands (`selector.stuck_share`).
    #[serde(default)]
    pub share_schedule: Option<ProgressState>,
    /// Where `[improving]`'s progress test stands.
    #[serde(default)]
    pub progress: Option<ProgressState>,
}

/// An [`Algo`] as files: `(file name, bytes)` per component, and its non-tensor state.
pub struct Saved {
    pub files: Vec<(&'static str, Vec<u8>)>,
    pub state: AlgoState,
}

const EXPLOIT: &str = "exploit.safetensors";
const EXPLORE: &str = "explore.safetensors";
const INTRINSIC_VALUE: &str = "intrinsic_value.safetensors";
const GAIL: &str = "gail.safetensors";

impl Algo {
    /// Everything a resumed run needs: `exploit.safetensors` (πi, Vi and their Adam state), for
    /// M2/M3 also `explore.safetensors` (πe, Ve), with an intrinsic reward (M2, M3, `[bonus]`)
    /// `icm.safetensors` or `rnd.safetensors`, with PPO + RND `intrinsic_value.safetensors`
    /// (V_i), for M3 `gail.safetensors` (the discriminator), and the [`AlgoState`].
    pub fn state(&self) -> Result<Saved> {
        let mut files = vec![(EXPLOIT, self.exploit.to_safetensors().context("serialising πi")?)];
        if let Some(pe) = &self.explore {
            files.push((EXPLORE, pe.to_safetensors().context("serialising πe")?));
        }
        if let Some(c) = &self.curiosity {
            files.push((c.file_name(), c.to_safetensors().context("serialising the intrinsic reward's model")?));
        }
        if let Some(v) = self.bonus.as_ref().and_then(|b| b.critic()) {
            files.push((INTRINSIC_VALUE, v.to_safetensors().context("serialising the intrinsic value head")?));
        }
        if let Some(im) = &self.gail {
            files.push((GAIL, im.gail.to_safetensors().context("serialising the discriminator")?));
        }
        let state = AlgoState {
            obs_norm: self.norm.obs.clone(),
            reward_scalers: self.norm.extrinsic.clone(),
            intrinsic_scalers: self.norm.intrinsic.clone(),
            gail_scalers: self.norm.gail.clone(),
            exploit_shuffle: Some(RngState::of(self.exploit.shuffle_rng())),
            explore_shuffle: self.explore.as_ref().map(|pe| RngState::of(pe.shuffle_rng())),
            icm_shuffle: self.curiosity.as_ref().map(|c| RngState::of(c.shuffle_rng())),
            intrinsic_value_shuffle: self
                .bonus
                .as_ref()
                .and_then(|b| b.critic())
                .map(|v| RngState::of(v.shuffle_rng())),
            gail_shuffle: self.gail.as_ref().map(|im| RngState::of(im.gail.rng())),
            lambda: self.choices.target.map(|_| self.choices.lambda),
            share_schedule: self.choices.schedule.as_ref().map(|s| s.progress.state.clone()),
            progress: self.improving.as_ref().map(|r| r.progress.state.clone()),
        };
        Ok(Saved { files, state })
    }

    /// Restores what [`Algo::state`] saved into an `Algo` built for the same config and spaces;
    /// `read(file)` returns a file's bytes (its error names the file). A generator the state
    /// lacks (a checkpoint older than it) keeps its fresh seed.
    pub fn restore(&mut self, state: &AlgoState, read: impl Fn(&str) -> Result<Vec<u8>>) -> Result<()> {
        self.exploit.load_safetensors(&read(EXPLOIT)?).with_context(|| format!("loading {EXPLOIT}"))?;
        if let Some(rng) = &state.exploit_shuffle {
            self.exploit.set_shuffle_rng(rng.restore()?);
        }
        if let Some(pe) = self.explore.as_mut() {
            pe.load_safetensors(&read(EXPLORE)?).with_context(|| format!("loading {EXPLORE}"))?;
            if let Some(rng) = &state.explore_shuffle {
                pe.set_shuffle_rng(rng.restore()?);
            }
        }
        if let Some(c) = self.curiosity.as_mut() {
            let file = c.file_name();
            c.load_safetensors(&read(file)?).with_context(|| format!("loading {file}"))?;
            if let Some(rng) = &state.icm_shuffle {
                c.set_shuffle_rng(rng.restore()?);
            }
        }
        if let Some(v) = self.bonus.as_mut().and_then(|b| b.critic_mut()) {
            v.load_safetensors(&read(INTRINSIC_VALUE)?).with_context(|| format!("loading {INTRINSIC_VALUE}"))?;
            if let Some(rng) = &state.intrinsic_value_shuffle {
                v.set_shuffle_rng(rng.restore()?);
            }
        }
        if let Some(im) = self.gail.as_mut() {
            im.gail.load_safetensors(&read(GAIL)?).with_context(|| format!("loading {GAIL}"))?;
            if let Some(rng) = &state.gail_shuffle {
                im.gail.set_rng(rng.restore()?);
            }
        }
        self.norm.obs = state.obs_norm.clone();
        self.norm.extrinsic = state.reward_scalers.clone();
        self.norm.intrinsic = state.intrinsic_scalers.clone();
        self.norm.gail = state.gail_scalers.clone();
        // Before λ: the settings chosen may turn the adaptive λ on.
        if let (Some(saved), Some(rule)) = (&state.progress, self.improving.as_mut()) {
            rule.progress.state = saved.clone();
            self.apply_progress();
        }
        if let (Some(lambda), Some(_)) = (state.lambda, self.choices.target) {
            self.choices.lambda = lambda;
        }
        if let (Some(saved), Some(schedule)) = (&state.share_schedule, self.choices.schedule.as_mut()) {
            schedule.progress.state = saved.clone();
            self.choices.target = Some(schedule.share());
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::Rng;

    #[test]
    fn rng_state_restores_the_exact_stream_position() {
        let mut a = ChaCha8Rng::seed_from_u64(9);
        for _ in 0..1001 {
            a.random::<u32>();
        }
        let mut b = RngState::of(&a).restore().unwrap();
        let xs: Vec<u64> = (0..8).map(|_| a.random()).collect();
        let ys: Vec<u64> = (0..8).map(|_| b.random()).collect();
        assert_eq!(xs, ys);
    }
}
