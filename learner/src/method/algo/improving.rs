//! `[improving]`: the base settings while πi is stuck (and at the start, before the progress
//! test can compare), the section's replacements while it improves (docs/design.md §2).

use super::Algo;
use crate::config::{Config, ExploreConfig, ImprovingConfig, StuckSignal};
use crate::method::share::Progress;
use crate::method::UpdateStats;
use crate::rl::batch::Batch;

/// The rule: the progress test and the two settings it chooses between.
pub(in crate::method) struct Improving {
    pub(in crate::method) progress: Progress,
    signal: StuckSignal,
    stuck: Settings,
    improving: Settings,
}

/// What the rule switches.
#[derive(Debug, Clone)]
struct Settings {
    explore: ExploreConfig,
    /// πe's PPO epochs.
    explore_epochs: usize,
    sil_weight: f32,
    target_exploit_share: Option<f64>,
    segment: u32,
}

impl Improving {
    pub(super) fn new(cfg: &Config) -> Option<Improving> {
        let c: &ImprovingConfig = &cfg.improving;
        let patience = c.patience?;
        let stuck = Settings {
            explore: cfg.explore.clone(),
            explore_epochs: cfg.explore.update_epochs.unwrap_or(cfg.ppo.update_epochs),
            sil_weight: cfg.sil.weight,
            target_exploit_share: cfg.selector.target_exploit_share,
            segment: cfg.selector.segment,
        };
        let (explore, sil) = c.applied(&cfg.explore, &cfg.sil);
        let improving = Settings {
            explore_epochs: explore.update_epochs.unwrap_or(cfg.ppo.update_epochs),
            explore,
            sil_weight: sil.weight,
            target_exploit_share: c.target_exploit_share.or(cfg.selector.target_exploit_share),
            segment: c.segment.unwrap_or(cfg.selector.segment),
        };
        Some(Improving { progress: Progress::new(patience, c.tolerance, true), signal: c.signal, stuck, improving })
    }

    pub(super) fn signal(&self) -> StuckSignal {
        self.signal
    }
}

impl Algo {
    /// Reads the batch into the progress test and puts the settings it chooses in force, for
    /// the next update and the next weights.
    pub(super) fn follow_progress(&mut self, batch: &Batch, signal: Option<&[f32]>, stats: &mut UpdateStats) {
        let Some(rule) = self.improving.as_mut() else { return };
        stats.own_reward = rule.progress.observe(&batch.selected, signal.unwrap_or(&batch.rewards));
        stats.improving = Some(!rule.progress.stuck());
        self.apply_progress();
    }

    /// The settings the progress test's reading chooses (also on restoring a run).
    pub(in crate::method) fn apply_progress(&mut self) {
        let Some(rule) = self.improving.as_ref() else { return };
        let s = if rule.progress.stuck() { &rule.stuck } else { &rule.improving };
        if let Some(pe) = self.explore.as_mut() {
            pe.cfg.update_epochs = s.explore_epochs;
        }
        if let Some(sil) = self.sil.as_mut() {
            sil.set_weight(s.sil_weight);
        }
        self.explore_cfg = s.explore.clone();
        self.choices.target = s.target_exploit_share;
        self.choices.segment = s.segment;
    }
}
