//! "Explore when stuck" (`selector.stuck_share`, off when absent): the exploit share the
//! adaptive λ aims at follows πi's progress instead of staying fixed.
//!
//! ```text
//! r̄_now    = Σ r_env / #steps over the steps πi chose in the last P iterations   (P = patience)
//! r̄_before = the same over the P iterations before those
//! share    = selector.stuck_share            if r̄_now ≤ r̄_before   (stuck: explore)
//!            selector.target_exploit_share   otherwise, and for the first 2P iterations
//! ```
//!
//! No fixed share serves every task (lab/m2-rounds.md): a dense reward that πi keeps
//! improving on wants πe rarely, a sparse one where πi has settled on waiting wants πe often
//! (0.5–0.75). The signal is the task's own reward on πi's steps, so a plateau at "never
//! succeed" reads as stuck and a rising MuJoCo return as progress. With
//! `selector.stuck_signal = "extrinsic"` it is πi's whole extrinsic reward before scaling
//! (w_env·r_env + w_gail·r_gail): on M3, πi earns no env reward before its first success, so
//! on the env reward alone it reads as stuck from the start while it is learning to imitate.
//! The discriminator's reward drifts down as it learns, though (lab/m2-rounds.md).
//!
//! The test compares two adjacent windows, not the window with its best so far. Even on πi's
//! steps alone the reward depends on the share (πe's stretches leave πi in worse states), so
//! against a best set at the higher share a run that once turned to exploring can never read
//! as improving again: Walker2d stayed at the stuck share from 300k steps to the end
//! (lab/m2-rounds.md). Adjacent windows judge each share by its own trend once P
//! iterations have passed since a switch, which also makes every switch hold for about P.
//!
//! The idea is Agent57's meta-controller choosing how much to explore from the returns it sees
//! (Badia et al. 2020) and the switching between explore and exploit modes of Pîslar et al.
//! 2022 ("When should agents explore?"), here driven by a plateau test; the share itself is
//! then met by the adaptive λ (homeostasis, as there).

use std::collections::VecDeque;

use serde::{Deserialize, Serialize};

use crate::method::selector::EXPLOIT;

/// The schedule's position: what a checkpoint keeps so a resumed run picks the same shares.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct ShareState {
    /// (Σ r_env, steps) of πi's steps, one entry per iteration, the last 2P, newest last.
    pub window: VecDeque<(f64, u64)>,
    pub stuck: bool,
}

#[derive(Debug, Clone)]
pub struct ShareSchedule {
    improving: f64,
    stuck: f64,
    patience: usize,
    pub(super) state: ShareState,
}

impl ShareSchedule {
    pub fn new(improving: f64, stuck: f64, patience: u64) -> ShareSchedule {
        ShareSchedule { improving, stuck, patience: patience as usize, state: ShareState::default() }
    }

    /// Folds one batch in, `rewards` being the signal per step (`selector.stuck_signal`);
    /// returns r̄_now (`None` while πi has not acted in the window).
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
            // A window where πi never acted tells nothing: the choice stands.
            if let (Some(now), Some(before)) = (now, before) {
                s.stuck = now <= before;
            }
        }
        now
    }

    /// The exploit share the next λ aims at.
    pub fn share(&self) -> f64 {
        if self.state.stuck {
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
        assert!(!s.state.stuck);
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
}
