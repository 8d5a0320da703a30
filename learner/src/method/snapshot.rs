//! Policy snapshots (the paper's Fig. 5): μ and σ of πi and πe, D and the selector's choice over
//! a fixed grid of raw states, taken every `snapshots.every_iterations` iterations and appended
//! to `runs/<name>/snapshots.jsonl` for a later report.

use anyhow::{bail, Result};
use serde_json::{json, Value};

use super::Algo;
use crate::config::SnapshotConfig;
use crate::method::selector;
use crate::nn::MlpWork;

impl SnapshotConfig {
    /// The grid's raw states, row-major `(N, D)`, the last dimension varying fastest.
    pub fn grid(&self, obs_dim: usize) -> Result<Vec<f32>> {
        if self.points.len() != obs_dim {
            bail!("snapshots grid has {} dimensions, the env's observations {obs_dim}", self.points.len());
        }
        let total: usize = self.points.iter().product();
        let mut out = Vec::with_capacity(total * obs_dim);
        for idx in 0..total {
            let mut rest = idx;
            let mut row = vec![0f32; obs_dim];
            for j in (0..obs_dim).rev() {
                let (p, i) = (self.points[j], rest % self.points[j]);
                rest /= p;
                row[j] = if p == 1 {
                    self.low[j]
                } else {
                    self.low[j] + (self.high[j] - self.low[j]) * i as f32 / (p - 1) as f32
                };
            }
            out.extend(row);
        }
        Ok(out)
    }
}

impl Algo {
    /// μ, σ of both policies, D and the choice on `states` (raw, `(N, D)`); πe's part is absent
    /// for M1.
    pub fn snapshot(&self, states: &[f32]) -> Result<Value> {
        let d = self.spaces.obs_dim;
        let n = states.len() / d;
        let mut obs = vec![0f32; states.len()];
        self.norm.obs.normalize(states, &mut obs)?;
        let mut work = MlpWork::default();
        let rows = |flat: &[f32], w: usize| -> Vec<Vec<f32>> { flat.chunks(w).map(<[f32]>::to_vec).collect() };
        let sigma = |ls: &[f32]| -> Vec<f32> { ls.iter().map(|l| l.exp()).collect() };
        let a = self.spaces.act_dim;
        let pi = &self.exploit.ac;
        let mut v = json!({
            "states": rows(states, d),
            "mu_i": rows(pi.policy_mean(&obs, n, &mut work)?, a),
            "sigma_i": sigma(&pi.log_std),
        });
        if let Some(pe) = &self.explore {
            let kl = selector::divergences(pi, &pe.ac, &obs, n, &mut work)?;
            v["mu_e"] = json!(rows(pe.ac.policy_mean(&obs, n, &mut work)?, a));
            v["sigma_e"] = json!(sigma(&pe.ac.log_std));
            v["selected"] = json!(kl.iter().map(|&k| selector::choose(k, self.choices.lambda)).collect::<Vec<_>>());
            v["kl"] = json!(kl);
        }
        Ok(v)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn grid_spans_the_box_last_dimension_fastest() {
        let c = SnapshotConfig { every_iterations: 1, low: vec![-1.0, 0.0], high: vec![1.0, 10.0], points: vec![3, 2] };
        c.validate().unwrap();
        assert_eq!(c.grid(2).unwrap(), vec![-1.0, 0.0, -1.0, 10.0, 0.0, 0.0, 0.0, 10.0, 1.0, 0.0, 1.0, 10.0]);
        assert!(c.grid(3).is_err());
        let bad = SnapshotConfig { points: vec![3], ..c.clone() };
        assert!(bad.validate().is_err());
        let huge = SnapshotConfig { points: vec![1000, 1000], ..c };
        assert!(huge.validate().is_err());
    }
}
