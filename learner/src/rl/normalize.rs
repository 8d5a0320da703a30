//! Running statistics and the two normalisers CleanRL's continuous-action setup uses.
//!
//! [`RunningMeanStd`] keeps per-feature mean and (population) variance in f64 with Chan et al.'s
//! parallel merge, so batches and whole normalisers combine exactly:
//! ```text
//! δ = μ_b − μ_a,  n = n_a + n_b
//! μ = μ_a + δ·n_b/n
//! M2 = var_a·n_a + var_b·n_b + δ²·n_a·n_b/n,   var = M2 / n
//! ```
//! Like Gymnasium's RunningMeanStd it starts at mean 0, var 1, count 1e-4 (so the first batch
//! dominates but division by zero cannot happen).
//!
//! Observations: `clip((x − μ)/sqrt(var + 1e-8), −10, 10)` (docs/design.md §2).
//! Rewards ([`RewardScaler`], Gymnasium NormalizeReward + CleanRL's clip): per env a running
//! discounted return `G ← γ·G + r`, the std of G over all envs and steps, and
//! `r̃ = clip(r / sqrt(var_G + 1e-8), −10, 10)`; G restarts at 0 after an episode end.
//!
//! Both refuse, whole and before any state changes, a batch holding a value that is not finite or
//! beyond [`MAX_BOUND`] (1e18): one such value would wreck the statistics for the rest of the
//! run (an observation of 1e25 gives a variance of 1e50, which is ∞ in the f32 every Weights
//! message ships). Observations and env rewards meet the run's `[guard]` bounds at admission
//! first; for the learner-made intrinsic and GAIL rewards this refusal is the rule, and fails the
//! update naming the stream (docs/design.md §2 "Bad numbers").

use serde::{Deserialize, Serialize};

use crate::config::MAX_BOUND;

#[derive(Debug, thiserror::Error, PartialEq)]
pub enum NormalizeError {
    #[error("{what}: length {got} is not a multiple of / equal to {dim}")]
    Shape { what: &'static str, got: usize, dim: usize },
    #[error("non-finite value in {0}")]
    NonFinite(&'static str),
    #[error("{what}[{index}] = {value:e} is beyond ±{MAX_BOUND:e}: refused, statistics unchanged")]
    Beyond { what: &'static str, index: usize, value: f32 },
}

/// Refuses a batch with a value that is not finite or beyond ±[`MAX_BOUND`].
fn check_values(what: &'static str, batch: &[f32]) -> Result<(), NormalizeError> {
    if batch.iter().any(|x| !x.is_finite()) {
        return Err(NormalizeError::NonFinite(what));
    }
    match batch.iter().position(|x| x.abs() as f64 > MAX_BOUND) {
        Some(index) => Err(NormalizeError::Beyond { what, index, value: batch[index] }),
        None => Ok(()),
    }
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct RunningMeanStd {
    pub mean: Vec<f64>,
    pub var: Vec<f64>,
    pub count: f64,
}

impl RunningMeanStd {
    pub fn new(dim: usize) -> Self {
        RunningMeanStd { mean: vec![0.0; dim], var: vec![1.0; dim], count: 1e-4 }
    }

    /// The first statistic that is not finite: `(field, index, value)`.
    pub fn first_bad(&self) -> Option<(&'static str, usize, f64)> {
        let fields = [("mean", &self.mean[..]), ("var", &self.var[..]), ("count", std::slice::from_ref(&self.count))];
        fields.into_iter().find_map(|(f, v)| v.iter().position(|x| !x.is_finite()).map(|i| (f, i, v[i])))
    }

    pub fn dim(&self) -> usize {
        self.mean.len()
    }

    /// Fold in a batch `(n, dim)` row-major. Non-finite input, or input beyond ±[`MAX_BOUND`],
    /// is rejected whole (statistics poisoned by one such value would never recover).
    pub fn update(&mut self, batch: &[f32]) -> Result<(), NormalizeError> {
        let d = self.dim();
        if d == 0 || batch.len() % d != 0 {
            return Err(NormalizeError::Shape { what: "batch", got: batch.len(), dim: d });
        }
        check_values("batch", batch)?;
        let n = batch.len() / d;
        if n == 0 {
            return Ok(());
        }
        let mut mean = vec![0.0f64; d];
        for row in batch.chunks_exact(d) {
            mean.iter_mut().zip(row).for_each(|(m, &x)| *m += x as f64);
        }
        mean.iter_mut().for_each(|m| *m /= n as f64);
        let mut var = vec![0.0f64; d];
        for row in batch.chunks_exact(d) {
            for j in 0..d {
                let e = row[j] as f64 - mean[j];
                var[j] += e * e;
            }
        }
        var.iter_mut().for_each(|v| *v /= n as f64);
        self.merge(&RunningMeanStd { mean, var, count: n as f64 })
    }

    /// Chan's parallel combination with another set of statistics of the same dimension.
    pub fn merge(&mut self, other: &RunningMeanStd) -> Result<(), NormalizeError> {
        if other.dim() != self.dim() {
            return Err(NormalizeError::Shape { what: "merge", got: other.dim(), dim: self.dim() });
        }
        let (na, nb) = (self.count, other.count);
        let n = na + nb;
        for j in 0..self.dim() {
            let delta = other.mean[j] - self.mean[j];
            let m2 = self.var[j] * na + other.var[j] * nb + delta * delta * na * nb / n;
            self.mean[j] += delta * nb / n;
            self.var[j] = m2 / n;
        }
        self.count = n;
        Ok(())
    }
}

/// Observation normaliser: running statistics plus the clip range.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ObsNormalizer {
    pub rms: RunningMeanStd,
    pub clip: f32,
    pub eps: f64,
}

impl ObsNormalizer {
    pub fn new(dim: usize) -> Self {
        ObsNormalizer { rms: RunningMeanStd::new(dim), clip: 10.0, eps: 1e-8 }
    }

    pub fn update(&mut self, raw: &[f32]) -> Result<(), NormalizeError> {
        self.rms.update(raw)
    }

    /// `out = clip((raw − μ)/sqrt(var + eps), −clip, clip)`, rows of `dim`.
    pub fn normalize(&self, raw: &[f32], out: &mut [f32]) -> Result<(), NormalizeError> {
        let d = self.rms.dim();
        if d == 0 || raw.len() % d != 0 || out.len() != raw.len() {
            return Err(NormalizeError::Shape { what: "obs", got: raw.len(), dim: d });
        }
        let scale: Vec<f32> = self.rms.var.iter().map(|v| (1.0 / (v + self.eps).sqrt()) as f32).collect();
        let mean: Vec<f32> = self.rms.mean.iter().map(|&m| m as f32).collect();
        for (o, r) in out.chunks_exact_mut(d).zip(raw.chunks_exact(d)) {
            for j in 0..d {
                o[j] = ((r[j] - mean[j]) * scale[j]).clamp(-self.clip, self.clip);
            }
        }
        Ok(())
    }
}

/// Return-based reward scaling, one discounted-return accumulator per env.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct RewardScaler {
    pub gamma: f64,
    pub eps: f64,
    pub clip: f32,
    pub returns: Vec<f64>,
    pub rms: RunningMeanStd,
}

impl RewardScaler {
    pub fn new(num_envs: usize, gamma: f64) -> Self {
        RewardScaler { gamma, eps: 1e-8, clip: 10.0, returns: vec![0.0; num_envs], rms: RunningMeanStd::new(1) }
    }

    /// The first non-finite accumulator or statistic: `(field, index, value)`.
    pub fn first_bad(&self) -> Option<(&'static str, usize, f64)> {
        match self.returns.iter().position(|g| !g.is_finite()) {
            Some(i) => Some(("returns", i, self.returns[i])),
            None => self.rms.first_bad(),
        }
    }

    /// Restart env `k`'s discounted return (episode end seen out of band).
    pub fn reset(&mut self, k: usize) {
        if let Some(g) = self.returns.get_mut(k) {
            *g = 0.0;
        }
    }

    /// One vector-env step: `rewards[k]`, `ended[k]` (terminated or truncated) → `out[k]`.
    /// Order as Gymnasium's NormalizeReward: G ← γG + r, update stats with G, scale r,
    /// then zero G where the episode ended.
    pub fn scale_step(&mut self, rewards: &[f32], ended: &[u8], out: &mut [f32]) -> Result<(), NormalizeError> {
        let k = self.returns.len();
        if rewards.len() != k || ended.len() != k || out.len() != k {
            return Err(NormalizeError::Shape { what: "rewards", got: rewards.len(), dim: k });
        }
        check_values("rewards", rewards)?;
        for (g, &r) in self.returns.iter_mut().zip(rewards) {
            *g = *g * self.gamma + r as f64;
        }
        let gs: Vec<f32> = self.returns.iter().map(|&g| g as f32).collect();
        self.rms.update(&gs)?;
        let inv = (1.0 / (self.rms.var[0] + self.eps).sqrt()) as f32;
        for i in 0..k {
            out[i] = (rewards[i] * inv).clamp(-self.clip, self.clip);
            if ended[i] != 0 {
                self.returns[i] = 0.0;
            }
        }
        Ok(())
    }

    /// A time-major `(T, K)` chunk, step by step (same as T calls to [`RewardScaler::scale_step`]).
    pub fn scale_chunk(&mut self, rewards: &[f32], ended: &[u8], out: &mut [f32]) -> Result<(), NormalizeError> {
        let k = self.returns.len();
        if k == 0 || rewards.len() % k != 0 || ended.len() != rewards.len() || out.len() != rewards.len() {
            return Err(NormalizeError::Shape { what: "rewards", got: rewards.len(), dim: k });
        }
        check_values("rewards", rewards)?; // the whole chunk first: a refusal changes nothing
        for ((r, e), o) in rewards.chunks_exact(k).zip(ended.chunks_exact(k)).zip(out.chunks_exact_mut(k)) {
            self.scale_step(r, e, o)?;
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn direct(data: &[f64]) -> (f64, f64) {
        let n = data.len() as f64;
        let m = data.iter().sum::<f64>() / n;
        (m, data.iter().map(|x| (x - m).powi(2)).sum::<f64>() / n)
    }

    #[test]
    fn batched_updates_and_merge_match_direct_statistics() {
        let data: Vec<f32> = (0..300).map(|i| ((i * 37 % 101) as f32) * 0.1 - 3.0).collect();
        let mut a = RunningMeanStd::new(3);
        a.update(&data[..90]).unwrap();
        a.update(&data[90..]).unwrap();
        let mut b = RunningMeanStd::new(3);
        b.update(&data[..150]).unwrap();
        let mut c = RunningMeanStd::new(3);
        c.update(&data[150..]).unwrap();
        b.merge(&c).unwrap();
        for j in 0..3 {
            let col: Vec<f64> = data.iter().skip(j).step_by(3).map(|&x| x as f64).collect();
            let (m, v) = direct(&col);
            for s in [&a, &b] {
                // The 1e-4 prior count shifts the figures by ~1e-6 relative.
                assert!((s.mean[j] - m).abs() < 1e-5 * (1.0 + m.abs()), "{} vs {m}", s.mean[j]);
                assert!((s.var[j] - v).abs() < 1e-5 * (1.0 + v), "{} vs {v}", s.var[j]);
            }
        }
        assert!(a.update(&data[..4]).is_err(), "ragged batch");
        assert!(a.update(&[f32::NAN, 0.0, 0.0]).is_err());
    }

    #[test]
    fn obs_normalize_and_clip() {
        let mut n = ObsNormalizer::new(2);
        n.update(&[0.0, 10.0, 2.0, 10.0, 4.0, 10.0]).unwrap();
        let mut out = [0.0f32; 4];
        n.normalize(&[2.0, 10.0, 1e9, 10.0], &mut out).unwrap();
        assert!(out[0].abs() < 1e-4, "mean maps to 0");
        // A constant feature: var comes only from the 1e-4 prior count, so the output is small
        // and finite, not NaN.
        assert!(out[1].is_finite() && out[1].abs() < 0.05, "{}", out[1]);
        assert_eq!(out[2], 10.0, "clipped");
        assert!(n.normalize(&[0.0; 3], &mut [0.0; 3]).is_err());
    }

    /// Before: an observation of 1e25 went in, the variance became 1e50 (∞ as the f32 Weights
    /// ship it) and every actor refused every later Weights message.
    #[test]
    fn an_observation_of_1e25_or_nan_leaves_the_statistics_unchanged() {
        let mut n = ObsNormalizer::new(2);
        n.update(&[0.0, 1.0, 2.0, 3.0]).unwrap();
        let before = n.clone();
        for bad in [1e25f32, -1e25, f32::NAN, f32::INFINITY] {
            let err = n.update(&[0.5, 1.5, bad, 0.0]).unwrap_err();
            assert!(matches!(err, NormalizeError::Beyond { index: 2, .. } | NormalizeError::NonFinite(_)), "{err}");
            assert_eq!(n, before, "{bad}: statistics unchanged");
        }
        assert!(n.update(&[1e18, 0.0]).is_ok(), "the largest bound a run may set still folds in");
        assert!(n.rms.var.iter().all(|&v| (v as f32).is_finite()), "and ships as a finite f32");
    }

    /// Before: a reward of 1e30 went into the return statistics (var_G ≈ 1e60) and every later
    /// reward of the stream scaled to ≈ 0: a silent end of learning.
    #[test]
    fn a_reward_of_1e30_or_nan_is_refused_and_changes_nothing() {
        let mut s = RewardScaler::new(2, 0.99);
        let mut out = [0.0f32; 4];
        s.scale_chunk(&[1.0, 2.0, 0.5, 1.0], &[0, 0, 0, 0], &mut out).unwrap();
        let before = s.clone();
        for bad in [1e30f32, f32::NAN] {
            // The bad reward is the chunk's last: the steps before it must not have been folded in.
            assert!(s.scale_chunk(&[1.0, 2.0, 0.5, bad], &[0, 0, 0, 0], &mut out).is_err());
            assert_eq!(s, before, "{bad}: scaler unchanged");
        }
    }

    #[test]
    fn reward_scaler_follows_the_recursion_and_resets() {
        let mut s = RewardScaler::new(2, 0.5);
        let mut out = [0.0f32; 2];
        s.scale_step(&[1.0, 2.0], &[0, 1], &mut out).unwrap();
        assert_eq!(s.returns, vec![1.0, 0.0], "env 1 ended: G restarts");
        s.scale_step(&[1.0, 2.0], &[0, 0], &mut out).unwrap();
        assert_eq!(s.returns, vec![1.5, 2.0]);
        // Statistics of G seen so far: {1, 2, 1.5, 2} (plus the 1e-4 prior).
        let (m, v) = direct(&[1.0, 2.0, 1.5, 2.0]);
        assert!((s.rms.mean[0] - m).abs() < 1e-3 && (s.rms.var[0] - v).abs() < 1e-3);
        let expect = 2.0 / (s.rms.var[0] + 1e-8).sqrt();
        assert!((out[1] as f64 - expect).abs() < 1e-5);
        // Tight, heavily counted statistics: a unit reward scales far beyond 10 and is clipped.
        s.rms = RunningMeanStd { mean: vec![0.0], var: vec![1e-4], count: 1e9 };
        s.returns = vec![0.0, 0.0];
        let mut big = [0.0f32; 2];
        s.scale_step(&[1.0, 0.0], &[0, 0], &mut big).unwrap();
        assert_eq!(big[0], 10.0, "clipped at 10");
        s.reset(0);
        assert_eq!(s.returns[0], 0.0);
        assert!(s.scale_step(&[1.0], &[0], &mut [0.0]).is_err());
    }
}
