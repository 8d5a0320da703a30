//! "Explore when stuck" (`selector.stuck_share`, off when absent; issue 16): the exploit share the
//! adaptive λ aims at follows πi's progress instead of staying fixed.
//!
//! ```text
//! r̄_k   = Σ r_env / #steps over the steps πi chose in iterations k−P+1 … k    (P = patience)
//! best  = max_j≤k r̄_j,   since = iterations since best last rose
//! share = selector.target_exploit_share   while since < P      (improving: exploit)
//!         selector.stuck_share            once since ≥ P       (stuck: explore)
//! ```
//!
//! No fixed share serves every task (docs/results/m2.md, round 7): a dense reward that πi keeps
//! improving on wants πe rarely (0.9), a sparse one where πi has settled on waiting wants πe
//! often (0.5–0.75). The signal is the task's own reward on πi's steps, so a plateau at "never
//! succeed" reads as stuck and a rising MuJoCo return as progress. Only πi's steps count: the
//! mixture's return would fall whenever πe acts more, which would keep a run stuck by its own
//! exploration. The idea is Agent57's meta-controller choosing how much to explore from the
//! returns it sees (Badia et al. 2020) and the switching between explore and exploit modes of
//! Pîslar et al. 2022 ("When should agents explore?"), here driven by a plateau test; the
//! share itself is then met by the adaptive λ (homeostasis, as there).

use std::collections::VecDeque;

use serde::{Deserialize, Serialize};

use crate::method::selector::EXPLOIT;
use crate::rl::batch::Batch;

/// The schedule's position: what a checkpoint keeps so a resumed run picks the same shares.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct ShareState {
    /// (Σ r_env, steps) of πi's steps, one entry per recent iteration, newest last.
    pub window: VecDeque<(f64, u64)>,
    pub best: Option<f64>,
    pub since_best: u64,
}

#[derive(Debug, Clone)]
pub struct ShareSchedule {
    improving: f64,
    stuck: f64,
    patience: u64,
    pub(super) state: ShareState,
}

impl ShareSchedule {
    pub fn new(improving: f64, stuck: f64, patience: u64) -> ShareSchedule {
        ShareSchedule { improving, stuck, patience, state: ShareState::default() }
    }

    /// Folds one batch in; returns r̄ (`None` while πi has not acted in the window).
    pub fn observe(&mut self, batch: &Batch) -> Option<f64> {
        let own = batch.selected.iter().zip(&batch.rewards).filter(|(&c, _)| c == EXPLOIT);
        let (sum, steps) = own.fold((0.0, 0u64), |(s, n), (_, &r)| (s + r as f64, n + 1));
        let s = &mut self.state;
        s.window.push_back((sum, steps));
        while s.window.len() as u64 > self.patience {
            s.window.pop_front();
        }
        let (sum, steps) = s.window.iter().fold((0.0, 0u64), |(a, n), (x, m)| (a + x, n + m));
        let mean = (steps > 0).then(|| sum / steps as f64);
        match (mean, s.best) {
            (Some(m), b) if b.is_none_or(|b| m > b) => {
                s.best = Some(m);
                s.since_best = 0;
            }
            _ => s.since_best += 1,
        }
        mean
    }

    /// The exploit share the next λ aims at.
    pub fn share(&self) -> f64 {
        if self.state.since_best < self.patience {
            self.improving
        } else {
            self.stuck
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::method::selector::EXPLORE;

    /// A batch of `n` steps, πi choosing the first `own` of them; πi's steps earn `r_own`, πe's
    /// `r_other`.
    fn batch(n: usize, own: usize, r_own: f32, r_other: f32) -> Batch {
        let selected: Vec<u8> = (0..n).map(|i| if i < own { EXPLOIT } else { EXPLORE }).collect();
        let rewards = selected.iter().map(|&s| if s == EXPLOIT { r_own } else { r_other }).collect();
        Batch { rewards, selected, ..Batch::default() }
    }

    #[test]
    fn a_plateau_switches_to_the_stuck_share_and_progress_back() {
        let mut s = ShareSchedule::new(0.9, 0.5, 3);
        // Rising, then flat until the window holds only the plateau: every mean a new best.
        for r in [0.0, 0.1, 0.2, 0.2, 0.2] {
            s.observe(&batch(8, 6, r, -5.0));
            assert_eq!(s.share(), 0.9, "rising: improving");
        }
        for k in 0..3 {
            assert_eq!(s.share(), 0.9, "not yet stuck after {k} flat iterations");
            s.observe(&batch(8, 6, 0.2, -5.0));
        }
        assert_eq!(s.share(), 0.5, "three iterations without a new best: stuck");
        assert_eq!(s.state.since_best, 3);
        // πe now acts more and earns far less: only πi's own steps count.
        s.observe(&batch(8, 2, 0.1, -50.0));
        assert_eq!(s.share(), 0.5);
        // πi's own reward rises above its best: back to exploiting.
        s.observe(&batch(8, 4, 1.0, -50.0));
        assert_eq!(s.share(), 0.9);
    }

    #[test]
    fn the_window_pools_steps_and_forgets_after_patience() {
        let mut s = ShareSchedule::new(0.9, 0.5, 2);
        assert_eq!(s.observe(&batch(4, 0, 0.0, 1.0)), None, "πi did not act: no figure");
        assert_eq!(s.share(), 0.9);
        assert_eq!(s.observe(&batch(4, 1, 4.0, 0.0)), Some(4.0));
        // (4·1 + 1·3) / 4 pooled by step, not by iteration.
        assert_eq!(s.observe(&batch(4, 3, 1.0, 0.0)), Some(7.0 / 4.0));
        // The first iteration has left the window of two.
        assert_eq!(s.observe(&batch(4, 1, 3.0, 0.0)), Some(6.0 / 4.0));
    }
}
