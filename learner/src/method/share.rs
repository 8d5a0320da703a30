//! Whether πi is making progress, and what follows from it: the share λ aims at under "explore
//! when stuck" (`selector.stuck_share`), and the whole `[improving]` settings (`algo/improving.rs`).
//!
//! ```text
//! r̄_now    = Σ r / #steps over the steps πi chose in the last P iterations   (P = patience)
//! r̄_before = the same over the P iterations before those
//! stuck    = r̄_now − r̄_before ≤ tolerance · (the range of the window means compared so far)
//! ```
//!
//! The signal is the task's own reward on πi's steps, so a plateau at "never succeed" reads as
//! stuck and a rising MuJoCo return as progress. The tolerance (0 under `selector.stuck_share`)
//! is what keeps a deceptive reward from reading as progress for ever: on MountainCar, before
//! the flag, πi earns more of the action cost −0.1·a² every time its actions shrink, so at no
//! tolerance it reads as improving until the run ends while the car stands still. Measured
//! against the range the run has covered, that creep falls below the tolerance within a few
//! windows of the climb flattening.
//!
//! The test compares two adjacent windows, not the window with its best so far. Even on πi's
//! steps alone the reward depends on the share (πe's stretches leave πi in worse states), so
//! against a best set at the higher share a run that once turned to exploring can never read
//! as improving again. Adjacent windows judge each share by its own trend once P iterations
//! have passed since a switch, which also makes every switch hold for about P.
//!
//! The idea is Agent57's meta-controller choosing how much to explore from the returns it sees
//! (Badia et al. 2020) and the switching between explore and exploit modes of Pîslar et al.
//! 2022 ("When should agents explore?"), here driven by a plateau test; the share itself is
//! then met by the adaptive λ (homeostasis, as there).

use std::collections::VecDeque;

use serde::{Deserialize, Serialize};

use crate::method::selector::EXPLOIT;

/// The test's position: what a checkpoint keeps so a resumed run reads the same.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct ProgressState {
    /// (Σ r, steps) of πi's steps, one entry per iteration, the last 2P, newest last.
    pub window: VecDeque<(f64, u64)>,
    pub stuck: bool,
    /// The lowest and highest window mean compared so far, whose gap scales the tolerance
    /// (absent in checkpoints from before it, which start it over).
    #[serde(default)]
    pub range: Option<(f64, f64)>,
}

/// Whether πi's reward per own step still rises: r̄_now against r̄_before over adjacent windows
/// of P iterations. A rise of at most `tolerance` × (the range of r̄_now seen so far) reads as
/// stuck, so a return that creeps toward a ceiling it has nearly reached (MountainCar's action
/// cost shrinking toward 0 while the flag is never found) stops counting as progress once the
/// creep is small against how far it has come.
#[derive(Debug, Clone)]
pub struct Progress {
    patience: usize,
    tolerance: f64,
    pub(super) state: ProgressState,
}

impl Progress {
    /// `stuck`: what the test reads until it has 2P iterations to compare.
    pub fn new(patience: u64, tolerance: f64, stuck: bool) -> Progress {
        Progress { patience: patience as usize, tolerance, state: ProgressState { stuck, ..ProgressState::default() } }
    }

    /// Folds one batch in, `rewards` being the signal per step; returns r̄_now (`None` while πi
    /// has not acted in the window).
    pub fn observe(&mut self, selected: &[u8], rewards: &[f32]) -> Option<f64> {
        let own = selected.iter().zip(rewards).filter(|(&c, _)| c == EXPLOIT);
        let (sum, steps) = own.fold((0.0, 0u64), |(s, n), (_, &r)| (s + r as f64, n + 1));
        let (p, s) = (self.patience, &mut self.state);
        s.window.push_back((sum, steps));
        while s.window.len() > 2 * p {
            s.window.pop_front();
        }
        let mean = |w: &mut dyn Iterator<Item = &(f64, u64)>| {
            let (sum, steps) = w.fold((0.0, 0u64), |(a, n), (x, m)| (a + x, n + m));
            (steps > 0).then(|| sum / steps as f64)
        };
        let now = mean(&mut s.window.iter().rev().take(p));
        if s.window.len() == 2 * p {
            let before = mean(&mut s.window.iter().take(p));
            // A window where πi never acted tells nothing: the reading stands.
            if let (Some(now), Some(before)) = (now, before) {
                let (lo, hi) = s.range.map_or((before, before), |r| r);
                let (lo, hi) = (lo.min(now).min(before), hi.max(now).max(before));
                s.range = Some((lo, hi));
                s.stuck = now - before <= self.tolerance * (hi - lo);
            }
        }
        now
    }

    pub fn stuck(&self) -> bool {
        self.state.stuck
    }
}

/// The explore-when-stuck share: `improving` while the test reads progress, `stuck` otherwise.
#[derive(Debug, Clone)]
pub struct ShareSchedule {
    improving: f64,
    stuck: f64,
    pub(super) progress: Progress,
}

impl ShareSchedule {
    /// The test at no tolerance, reading progress until it can compare.
    pub fn new(improving: f64, stuck: f64, patience: u64) -> ShareSchedule {
        ShareSchedule { improving, stuck, progress: Progress::new(patience, 0.0, false) }
    }

    pub fn observe(&mut self, selected: &[u8], rewards: &[f32]) -> Option<f64> {
        self.progress.observe(selected, rewards)
    }

    /// The exploit share the next λ aims at.
    pub fn share(&self) -> f64 {
        if self.progress.stuck() {
            self.stuck
        } else {
            self.improving
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::method::selector::EXPLORE;
    use crate::rl::batch::Batch;

    /// A batch of `n` steps, πi choosing the first `own` of them; πi's steps earn `r_own`, πe's
    /// `r_other`.
    fn batch(n: usize, own: usize, r_own: f32, r_other: f32) -> Batch {
        let selected: Vec<u8> = (0..n).map(|i| if i < own { EXPLOIT } else { EXPLORE }).collect();
        let rewards = selected.iter().map(|&s| if s == EXPLOIT { r_own } else { r_other }).collect();
        Batch { rewards, selected, ..Batch::default() }
    }

    impl ShareSchedule {
        fn observe_batch(&mut self, b: &Batch) -> Option<f64> {
            self.observe(&b.selected, &b.rewards)
        }
    }

    #[test]
    fn a_plateau_switches_to_the_stuck_share_and_progress_back() {
        let mut s = ShareSchedule::new(0.9, 0.5, 2);
        // Until 2P iterations have been seen there is no earlier window: improving, even flat.
        for _ in 0..3 {
            s.observe_batch(&batch(8, 6, 0.2, -5.0));
            assert_eq!(s.share(), 0.9);
        }
        assert!(!s.progress.stuck());
        // The fourth at the same reward: the last two equal the two before, so stuck.
        s.observe_batch(&batch(8, 6, 0.2, -5.0));
        assert_eq!(s.share(), 0.5, "flat: stuck");
        // πe now acts more and earns far less: only πi's own steps count, and they earn less.
        s.observe_batch(&batch(8, 2, 0.1, -50.0));
        assert_eq!(s.share(), 0.5);
        // πi's own reward rises above the window before: back to exploiting, although it is
        // below the best the earlier windows saw (0.2).
        s.observe_batch(&batch(8, 4, 0.125, -50.0));
        s.observe_batch(&batch(8, 4, 0.125, -50.0));
        assert_eq!(s.observe_batch(&batch(8, 4, 0.125, -50.0)), Some(0.125));
        assert_eq!(s.share(), 0.9, "0.125 over the last two against (0.1·2 + 0.125·4) / 6 before");
    }

    #[test]
    fn the_windows_pool_steps() {
        let mut s = ShareSchedule::new(0.9, 0.5, 2);
        assert_eq!(s.observe_batch(&batch(4, 0, 0.0, 1.0)), None, "πi did not act: no figure");
        assert_eq!(s.observe_batch(&batch(4, 1, 4.0, 0.0)), Some(4.0));
        // (4·1 + 1·3) / 4 pooled by step, not by iteration; the first has left the newer window.
        assert_eq!(s.observe_batch(&batch(4, 3, 1.0, 0.0)), Some(7.0 / 4.0));
        assert_eq!(s.share(), 0.9);
        // Now (1·3 + 1·3) / 6 = 1 against the window before, (0 + 4) / 1 = 4.
        assert_eq!(s.observe_batch(&batch(4, 3, 1.0, 0.0)), Some(1.0));
        assert_eq!(s.share(), 0.5);
        // A newer window where πi never acted leaves the choice as it was.
        s.observe_batch(&batch(4, 0, 0.0, 9.0));
        assert_eq!(s.observe_batch(&batch(4, 0, 0.0, 9.0)), None);
        assert_eq!(s.share(), 0.5);
    }

    #[test]
    fn a_rise_within_the_tolerance_of_the_range_reads_as_stuck() {
        // Starts stuck, as `[improving]` does, and stays so until two windows can be compared.
        let mut p = Progress::new(1, 0.1, true);
        assert_eq!(p.observe(&[EXPLOIT; 4], &[-10.0; 4]), Some(-10.0));
        assert!(p.stuck());
        // −10 → −5: the range is 5 wide, the rise 5 > 0.5.
        p.observe(&[EXPLOIT; 4], &[-5.0; 4]);
        assert!(!p.stuck());
        // −5 → −0.5: the range is now 9.5; 4.5 > 0.95.
        p.observe(&[EXPLOIT; 4], &[-0.5; 4]);
        assert!(!p.stuck());
        // −0.5 → −0.1: a rise, but 0.4 ≤ 0.1 · 9.9: stuck, where no tolerance reads progress.
        p.observe(&[EXPLOIT; 4], &[-0.1; 4]);
        assert!(p.stuck());
        let mut strict = Progress::new(1, 0.0, false);
        for r in [-10.0, -5.0, -0.5, -0.1] {
            strict.observe(&[EXPLOIT; 4], &[r; 4]);
        }
        assert!(!strict.stuck());
        // A jump (the flag found) is progress again: 5.1 > 0.1 · 15.
        p.observe(&[EXPLOIT; 4], &[5.0; 4]);
        assert!(!p.stuck());
        assert_eq!(p.state.range, Some((-10.0, 5.0)));
    }
}
