//! `[improving]`: the settings that replace `[selector]`, `[explore]` and `[sil]` values while πi
//! improves (the rule itself: `method/algo/improving.rs`), and their range checks.

use anyhow::{bail, Context, Result};
use serde::{Deserialize, Serialize};
use valex_protocol::Method;

use super::method::MAX_PATIENCE;
use super::{ExploreConfig, SelectorConfig, SilConfig, StuckSignal};

/// "Explore until πi shows progress" (`[improving]`; off by default): the run starts on the base
/// settings (`selector`, `explore`, `sil`) and, whenever the progress test of `method/share.rs`
/// reads that πi's reward per own step is rising by more than `tolerance` of the range it has
/// covered, each setting given here replaces its base value; when the rise stalls, the base
/// ones are back. Why: a task where πi has settled on a local optimum (the roundabouts before
/// the first exit, MountainCar before the flag) wants πe often, in held stretches, on curiosity
/// alone, while a reward πi keeps improving on (MuJoCo, GAIL's) wants πe rarely and pulling the
/// same way (lab/m2-rounds.md). What decides is what training shows, not the kind of task.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ImprovingConfig {
    /// P, the iterations in each of the test's two windows; absent: off.
    pub patience: Option<u64>,
    /// A rise of at most this share of the range the window means have covered reads as stuck.
    pub tolerance: f64,
    /// What the test reads on πi's steps.
    pub signal: StuckSignal,
    /// Replaces `explore.extrinsic_weight`.
    pub extrinsic_weight: Option<f32>,
    /// Replaces `explore.episodic`.
    pub episodic: Option<bool>,
    /// Replaces `sil.weight`.
    pub sil_weight: Option<f32>,
    /// Replaces `selector.target_exploit_share`.
    pub target_exploit_share: Option<f64>,
    /// Replaces `selector.segment` (0: a choice holds for the whole episode, as there).
    pub segment: Option<u32>,
    /// Replaces `explore.update_epochs`.
    pub explore_update_epochs: Option<usize>,
}

impl Default for ImprovingConfig {
    fn default() -> Self {
        ImprovingConfig {
            patience: None,
            tolerance: 0.1,
            signal: StuckSignal::Env,
            extrinsic_weight: None,
            episodic: None,
            sil_weight: None,
            target_exploit_share: None,
            segment: None,
            explore_update_epochs: None,
        }
    }
}

impl ImprovingConfig {
    /// `explore` and `sil` with this section's replacements.
    pub fn applied(&self, explore: &ExploreConfig, sil: &SilConfig) -> (ExploreConfig, SilConfig) {
        let mut e = explore.clone();
        let mut s = sil.clone();
        e.extrinsic_weight = self.extrinsic_weight.unwrap_or(e.extrinsic_weight);
        e.episodic = self.episodic.unwrap_or(e.episodic);
        e.update_epochs = self.explore_update_epochs.or(e.update_epochs);
        s.weight = self.sil_weight.unwrap_or(s.weight);
        (e, s)
    }

    pub fn validate(
        &self,
        method: Method,
        selector: &SelectorConfig,
        explore: &ExploreConfig,
        sil: &SilConfig,
    ) -> Result<()> {
        let Some(p) = self.patience else {
            if *self != ImprovingConfig::default() {
                bail!("the [improving] settings need improving.patience (the iterations in each window of the progress test)");
            }
            return Ok(());
        };
        if method == Method::M1 {
            bail!("[improving] switches πe's and the selector's settings: it needs method M2 or M3");
        }
        if !(1..=MAX_PATIENCE).contains(&p) {
            bail!("improving.patience must lie in 1..={MAX_PATIENCE} iterations, not {p}");
        }
        let t = self.tolerance;
        if !(t.is_finite() && (0.0..1.0).contains(&t)) {
            bail!("improving.tolerance must lie in [0, 1), not {t}");
        }
        if selector.stuck_share.is_some() {
            bail!("[improving] and selector.stuck_share both follow πi's progress: choose one");
        }
        if let Some(x) = self.target_exploit_share {
            if !(x > 0.0 && x < 1.0) {
                bail!("improving.target_exploit_share must lie strictly between 0 and 1, not {x}");
            }
            if selector.target_exploit_share.is_none() {
                bail!(
                    "improving.target_exploit_share needs selector.target_exploit_share (the share while πi is stuck)"
                );
            }
        }
        let (e, s) = self.applied(explore, sil);
        e.validate().context("with the [improving] settings")?;
        s.validate().context("with the [improving] settings")?;
        Ok(())
    }
}
