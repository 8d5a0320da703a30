//! Adam exactly as `torch.optim.Adam` (the optimiser CleanRL uses), per parameter tensor:
//!
//! ```text
//! t ← t + 1
//! m ← β1·m + (1 − β1)·g
//! v ← β2·v + (1 − β2)·g²
//! p ← p − (lr / (1 − β1ᵗ)) · m / ( sqrt(v) / sqrt(1 − β2ᵗ) + eps )
//! ```
//!
//! The step counter lives in [`Adam`] (one per optimiser); the moments live in one
//! [`AdamMoments`] per parameter tensor, so a model can own its tensors however it likes.
//! `lr` is public and meant to be set every update for linear annealing.

use serde::{Deserialize, Serialize};

/// Adam hyperparameters. CleanRL ppo_continuous_action: lr 3e-4, eps 1e-5, betas torch default.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct AdamConfig {
    pub lr: f32,
    pub beta1: f32,
    pub beta2: f32,
    pub eps: f32,
}

impl Default for AdamConfig {
    fn default() -> Self {
        AdamConfig { lr: 3e-4, beta1: 0.9, beta2: 0.999, eps: 1e-5 }
    }
}

/// First and second moments for one parameter tensor.
#[derive(Clone, Debug, PartialEq)]
pub struct AdamMoments {
    pub m: Vec<f32>,
    pub v: Vec<f32>,
}

impl AdamMoments {
    pub fn zeros(len: usize) -> Self {
        AdamMoments { m: vec![0.0; len], v: vec![0.0; len] }
    }
}

/// Optimiser step counter plus hyperparameters.
#[derive(Clone, Debug, PartialEq)]
pub struct Adam {
    pub cfg: AdamConfig,
    /// Number of completed steps (torch's `state["step"]`).
    pub t: u64,
}

impl Adam {
    pub fn new(cfg: AdamConfig) -> Self {
        Adam { cfg, t: 0 }
    }

    /// Set the learning rate (linear annealing: `lr = frac · lr0`, computed by the runner).
    pub fn set_lr(&mut self, lr: f32) {
        self.cfg.lr = lr;
    }

    /// Start a step: advances t. Call once per optimiser step, then [`Adam::update`] per tensor.
    pub fn begin_step(&mut self) {
        self.t += 1;
    }

    /// Apply the step `t` (after [`Adam::begin_step`]) to one tensor.
    pub fn update(&self, params: &mut [f32], grads: &[f32], st: &mut AdamMoments) {
        debug_assert!(params.len() == grads.len() && st.m.len() == params.len());
        let AdamConfig { lr, beta1: b1, beta2: b2, eps } = self.cfg;
        let t = self.t.max(1) as i32;
        let bc1 = 1.0 - (b1 as f64).powi(t);
        let bc2 = 1.0 - (b2 as f64).powi(t);
        let step = (lr as f64 / bc1) as f32;
        let inv_sqrt_bc2 = (1.0 / bc2.sqrt()) as f32;
        for (((p, &g), m), v) in params.iter_mut().zip(grads).zip(st.m.iter_mut()).zip(st.v.iter_mut()) {
            *m = b1 * *m + (1.0 - b1) * g;
            *v = b2 * *v + (1.0 - b2) * g * g;
            *p -= step * *m / (v.sqrt() * inv_sqrt_bc2 + eps);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Two steps by hand in f64 from the equations in the module doc.
    #[test]
    fn two_steps_match_hand_computation() {
        let cfg = AdamConfig { lr: 0.1, beta1: 0.9, beta2: 0.999, eps: 1e-5 };
        let mut adam = Adam::new(cfg);
        let mut p = vec![1.0f32, -2.0, 0.5];
        let g1 = [0.3f32, -1.0, 0.0];
        let g2 = [-0.2f32, 0.5, 2.0];
        let mut st = AdamMoments::zeros(3);
        adam.begin_step();
        adam.update(&mut p, &g1, &mut st);
        adam.begin_step();
        adam.update(&mut p, &g2, &mut st);

        for i in 0..3 {
            let (mut m, mut v, mut q) = (0.0f64, 0.0f64, [1.0f64, -2.0, 0.5][i]);
            for (t, g) in [(1, g1[i] as f64), (2, g2[i] as f64)] {
                m = 0.9 * m + 0.1 * g;
                v = 0.999 * v + 0.001 * g * g;
                let mhat = m / (1.0 - 0.9f64.powi(t));
                let denom = v.sqrt() / (1.0 - 0.999f64.powi(t)).sqrt() + 1e-5;
                q -= 0.1 * mhat / denom;
            }
            assert!((p[i] as f64 - q).abs() < 1e-6, "param {i}: {} vs {q}", p[i]);
        }
        assert_eq!(adam.t, 2);
    }

    #[test]
    fn set_lr_changes_step_size() {
        let mut a = Adam::new(AdamConfig::default());
        a.set_lr(1e-3);
        let mut p = vec![0.0f32];
        let mut st = AdamMoments::zeros(1);
        a.begin_step();
        a.update(&mut p, &[1.0], &mut st);
        assert!((p[0] + 1e-3).abs() < 1e-7, "{}", p[0]);
    }
}
