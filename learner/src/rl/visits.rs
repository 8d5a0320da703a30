//! Where training goes (`[visits]`): a histogram of two raw observation dimensions over a window
//! of iterations and, per cell, the mean intrinsic reward, the mean D = KL(πi ‖ πe) and the share
//! of steps πe took. On the roundabouts the two dimensions are the ego's position, so one window
//! shows where the ego drives, where curiosity pays and where the selector hands over.

use serde_json::{json, Value};

use crate::config::VisitsConfig;

/// Sums over the steps of the current window, one entry per cell (row-major, `dims[0]` first).
pub struct Visits {
    cfg: VisitsConfig,
    counts: Vec<u64>,
    explored: Vec<u64>,
    kl_sum: Vec<f64>,
    intrinsic_sum: Vec<f64>,
    /// Steps that fell outside the grid, so a too-small box shows in the file.
    outside: u64,
}

/// One window's steps, row-aligned (`kl`, `selected`, `intrinsic` empty for M1).
pub struct Steps<'a> {
    pub obs: &'a [f32],
    pub obs_dim: usize,
    pub kl: &'a [f32],
    pub selected: &'a [u8],
    pub intrinsic: Option<&'a [f32]>,
}

impl Visits {
    pub fn new(cfg: VisitsConfig) -> Visits {
        let cells = cfg.bins[0] * cfg.bins[1];
        Visits {
            cfg,
            counts: vec![0; cells],
            explored: vec![0; cells],
            kl_sum: vec![0.0; cells],
            intrinsic_sum: vec![0.0; cells],
            outside: 0,
        }
    }

    fn cell(&self, x: f32, y: f32) -> Option<usize> {
        let c = &self.cfg;
        let bin = |v: f32, j: usize| {
            let u = (v - c.low[j]) / (c.high[j] - c.low[j]);
            (0.0..1.0).contains(&u).then(|| ((u * c.bins[j] as f32) as usize).min(c.bins[j] - 1))
        };
        Some(bin(x, 0)? * c.bins[1] + bin(y, 1)?)
    }

    pub fn add(&mut self, s: &Steps<'_>) {
        let n = s.obs.len() / s.obs_dim.max(1);
        let [dx, dy] = self.cfg.dims;
        for i in 0..n {
            let row = &s.obs[i * s.obs_dim..(i + 1) * s.obs_dim];
            let Some(c) = self.cell(row[dx], row[dy]) else {
                self.outside += 1;
                continue;
            };
            self.counts[c] += 1;
            if let Some(&k) = s.kl.get(i) {
                self.kl_sum[c] += k as f64;
            }
            self.explored[c] += u64::from(s.selected.get(i) == Some(&1));
            if let Some(r) = s.intrinsic.and_then(|r| r.get(i)) {
                self.intrinsic_sum[c] += *r as f64;
            }
        }
    }

    /// The window as one line of `visits.jsonl` (means null where a cell has no steps), and a
    /// fresh window.
    pub fn take(&mut self, m2: bool, stamp: Value) -> Value {
        let mean = |sum: &[f64]| -> Vec<Value> {
            sum.iter()
                .zip(&self.counts)
                .map(|(&s, &n)| if n > 0 { json!(round4(s / n as f64)) } else { Value::Null })
                .collect()
        };
        let explored: Vec<f64> = self.explored.iter().map(|&e| e as f64).collect();
        let c = &self.cfg;
        let mut row = json!({
            "dims": c.dims, "low": c.low, "high": c.high, "bins": c.bins,
            "counts": self.counts, "outside": self.outside,
        });
        if m2 {
            row["explore_share"] = json!(mean(&explored));
            row["kl_mean"] = json!(mean(&self.kl_sum));
            row["intrinsic_mean"] = json!(mean(&self.intrinsic_sum));
        }
        if let (Some(r), Some(s)) = (row.as_object_mut(), stamp.as_object()) {
            r.extend(s.clone());
        }
        *self = Visits::new(self.cfg.clone());
        row
    }
}

/// Four significant digits: the file is for pictures, and 4000 cells a line add up.
fn round4(x: f64) -> f64 {
    if x == 0.0 || !x.is_finite() {
        return x;
    }
    let scale = 10f64.powi(3 - x.abs().log10().floor() as i32);
    (x * scale).round() / scale
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cfg() -> VisitsConfig {
        VisitsConfig { every_iterations: 1, dims: [1, 0], low: [0.0, -1.0], high: [1.0, 1.0], bins: [2, 4] }
    }

    #[test]
    fn steps_land_in_their_cells_with_their_figures() {
        let mut v = Visits::new(cfg());
        // obs rows (d0, d1, d2); dims = [1, 0]: x = d1 ∈ [0, 1) in 2 bins, y = d0 ∈ [-1, 1) in 4.
        let obs = [-0.9, 0.2, 9.0, -0.9, 0.3, 9.0, 0.6, 0.7, 9.0, 0.0, 1.5, 9.0];
        v.add(&Steps {
            obs: &obs,
            obs_dim: 3,
            kl: &[0.1, 0.3, 0.5, 0.7],
            selected: &[1, 0, 1, 1],
            intrinsic: Some(&[1.0, 3.0, 5.0, 7.0]),
        });
        let row = v.take(true, json!({"iteration": 4}));
        let counts: Vec<u64> = serde_json::from_value(row["counts"].clone()).unwrap();
        // Cell (x bin 0, y bin 0) = 0 holds the first two steps, (1, 3) = 7 the third; the fourth is outside.
        assert_eq!(counts, vec![2, 0, 0, 0, 0, 0, 0, 1]);
        assert_eq!(row["outside"], 1);
        assert_eq!(row["explore_share"][0], 0.5);
        assert_eq!(row["kl_mean"][0], 0.2);
        assert_eq!(row["intrinsic_mean"][7], 5.0);
        assert!(row["kl_mean"][1].is_null());
        assert_eq!(row["iteration"], 4);
        // The window starts again.
        let empty = v.take(false, json!({}));
        assert_eq!(empty["counts"], json!(vec![0; 8]));
        assert!(empty.get("kl_mean").is_none(), "M1 lines carry counts only");
    }

    #[test]
    fn four_significant_digits() {
        assert_eq!(round4(0.000123456), 0.0001235);
        assert_eq!(round4(98765.4), 98770.0);
        assert_eq!(round4(0.0), 0.0);
    }
}
