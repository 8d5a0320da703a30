//! Diagonal Gaussian policy head N(μ(s), diag σ²) with a state-independent learned log σ.
//! Per action row of dimension A (σ_j = exp(log σ_j)):
//!
//! ```text
//! log π(a)      = Σ_j [ −(a_j − μ_j)² / (2σ_j²) − log σ_j − ½ log 2π ]
//! ∂log π/∂μ_j    = (a_j − μ_j) / σ_j²
//! ∂log π/∂logσ_j = (a_j − μ_j)² / σ_j² − 1
//! H             = Σ_j [ ½ + ½ log 2π + log σ_j ]          ∂H/∂logσ_j = 1
//! KL(p‖q)       = Σ_j [ log(σq_j/σp_j) + (σp_j² + (μp_j − μq_j)²)/(2σq_j²) − ½ ]
//! ```
//!
//! The KL is the Policy Selector's D (docs/design.md §2, paper Eq. 2) with p = πi, q = πe.
//! Functions take one row; callers loop over the batch (μ is batch-major `(N, A)`).

use rand::Rng;
use rand_distr::StandardNormal;

/// ½ log 2π.
pub const HALF_LOG_2PI: f32 = 0.918_938_5;

/// log π(a | μ, σ) for one row.
#[inline]
pub fn log_prob(a: &[f32], mu: &[f32], log_std: &[f32]) -> f32 {
    debug_assert!(a.len() == mu.len() && mu.len() == log_std.len());
    let mut s = 0.0f32;
    for ((&a, &m), &ls) in a.iter().zip(mu).zip(log_std) {
        let z = (a - m) * (-ls).exp();
        s += -0.5 * z * z - ls - HALF_LOG_2PI;
    }
    s
}

/// Backward of `g · log π(a)` for one row: OVERWRITES `dmu` with g·∂logπ/∂μ and ADDS
/// g·∂logπ/∂logσ to `dlog_std` (log σ is shared by the batch, so its gradient accumulates).
#[inline]
pub fn log_prob_backward(a: &[f32], mu: &[f32], log_std: &[f32], g: f32, dmu: &mut [f32], dlog_std: &mut [f32]) {
    debug_assert!(a.len() == mu.len() && dmu.len() == mu.len() && dlog_std.len() == mu.len());
    for j in 0..a.len() {
        let inv_var = (-2.0 * log_std[j]).exp();
        let d = a[j] - mu[j];
        dmu[j] = g * d * inv_var;
        dlog_std[j] += g * (d * d * inv_var - 1.0);
    }
}

/// Differential entropy H (independent of μ). Its gradient wrt each log σ_j is 1.
#[inline]
pub fn entropy(log_std: &[f32]) -> f32 {
    log_std.iter().map(|&ls| 0.5 + HALF_LOG_2PI + ls).sum()
}

/// Closed-form KL(p‖q) between two diagonal Gaussians, computed in f64 for one row.
pub fn kl(mu_p: &[f32], log_std_p: &[f32], mu_q: &[f32], log_std_q: &[f32]) -> f64 {
    debug_assert!(mu_p.len() == mu_q.len() && log_std_p.len() == mu_p.len() && log_std_q.len() == mu_p.len());
    let mut s = 0.0f64;
    for j in 0..mu_p.len() {
        let (lp, lq) = (log_std_p[j] as f64, log_std_q[j] as f64);
        let var_p = (2.0 * lp).exp();
        let var_q = (2.0 * lq).exp();
        let dm = mu_p[j] as f64 - mu_q[j] as f64;
        s += (lq - lp) + (var_p + dm * dm) / (2.0 * var_q) - 0.5;
    }
    s
}

/// Draw a ~ N(μ, σ²) into `out` for one row.
pub fn sample<R: Rng + ?Sized>(mu: &[f32], log_std: &[f32], rng: &mut R, out: &mut [f32]) {
    debug_assert!(mu.len() == log_std.len() && out.len() == mu.len());
    for j in 0..mu.len() {
        let e: f32 = rng.sample(StandardNormal);
        out[j] = mu[j] + log_std[j].exp() * e;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    #[test]
    fn log_prob_matches_f64_formula_and_normalises() {
        let mu = [0.3f32, -1.0];
        let ls = [-0.5f32, 0.2];
        let a = [0.1f32, 0.4];
        let mut e = 0.0f64;
        for j in 0..2 {
            let s = (ls[j] as f64).exp();
            let z = (a[j] as f64 - mu[j] as f64) / s;
            e += -0.5 * z * z - s.ln() - 0.5 * (2.0 * std::f64::consts::PI).ln();
        }
        assert!((log_prob(&a, &mu, &ls) as f64 - e).abs() < 1e-5);
        // 1-D density integrates to 1 (trapezoid on ±10σ).
        let (m, l) = ([0.7f32], [-0.3f32]);
        let s = (-0.3f64).exp();
        let n = 20_000;
        let mut integral = 0.0;
        for i in 0..=n {
            let x = 0.7 - 10.0 * s + 20.0 * s * i as f64 / n as f64;
            let w = if i == 0 || i == n { 0.5 } else { 1.0 };
            integral += w * (log_prob(&[x as f32], &m, &l) as f64).exp() * 20.0 * s / n as f64;
        }
        assert!((integral - 1.0).abs() < 1e-4, "{integral}");
    }

    /// Central differences in f64-accumulated f32 wrt μ and log σ, rel. error < 1e-3.
    #[test]
    fn gradcheck_log_prob_and_entropy() {
        let mu = [0.3f32, -1.0, 0.05];
        let ls = [-0.5f32, 0.2, 0.0];
        let a = [0.1f32, 0.4, -0.6];
        let g = 1.7f32;
        let mut dmu = [0.0f32; 3];
        let mut dls = [0.0f32; 3];
        log_prob_backward(&a, &mu, &ls, g, &mut dmu, &mut dls);
        let h = 1e-3f32;
        for j in 0..3 {
            let (mut p, mut m) = (mu, mu);
            p[j] += h;
            m[j] -= h;
            let fd = g as f64 * (log_prob(&a, &p, &ls) as f64 - log_prob(&a, &m, &ls) as f64) / (2.0 * h as f64);
            assert!((fd - dmu[j] as f64).abs() < 1e-3 * fd.abs().max(1e-2), "dmu[{j}] {fd} vs {}", dmu[j]);
            let (mut p, mut m) = (ls, ls);
            p[j] += h;
            m[j] -= h;
            let fd = g as f64 * (log_prob(&a, &mu, &p) as f64 - log_prob(&a, &mu, &m) as f64) / (2.0 * h as f64);
            assert!((fd - dls[j] as f64).abs() < 1e-3 * fd.abs().max(1e-2), "dls[{j}] {fd} vs {}", dls[j]);
            let fd_h = (entropy(&p) as f64 - entropy(&m) as f64) / (2.0 * h as f64);
            assert!((fd_h - 1.0).abs() < 1e-3, "dH/dlogσ {fd_h}");
        }
    }

    #[test]
    fn entropy_matches_monte_carlo() {
        let mu = [0.0f32, 2.0];
        let ls = [-0.7f32, 0.4];
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let n = 200_000;
        let mut a = [0.0f32; 2];
        let mut acc = 0.0f64;
        for _ in 0..n {
            sample(&mu, &ls, &mut rng, &mut a);
            acc -= log_prob(&a, &mu, &ls) as f64;
        }
        let mc = acc / n as f64;
        assert!((mc - entropy(&ls) as f64).abs() < 0.01, "{mc} vs {}", entropy(&ls));
    }

    /// KL(p‖q) = E_p[log p − log q], estimated with 400k samples; standard error here ≈ 3e-3.
    #[test]
    fn kl_closed_form_matches_monte_carlo() {
        let mu_p = [0.2f32, -0.5, 1.0];
        let ls_p = [-0.3f32, 0.1, -1.0];
        let mu_q = [0.0f32, 0.3, 0.8];
        let ls_q = [0.0f32, -0.2, -0.5];
        let closed = kl(&mu_p, &ls_p, &mu_q, &ls_q);
        let mut rng = ChaCha8Rng::seed_from_u64(11);
        let n = 400_000;
        let mut a = [0.0f32; 3];
        let (mut s, mut s2) = (0.0f64, 0.0f64);
        for _ in 0..n {
            sample(&mu_p, &ls_p, &mut rng, &mut a);
            let d = log_prob(&a, &mu_p, &ls_p) as f64 - log_prob(&a, &mu_q, &ls_q) as f64;
            s += d;
            s2 += d * d;
        }
        let mean = s / n as f64;
        let se = ((s2 / n as f64 - mean * mean) / n as f64).sqrt();
        assert!((mean - closed).abs() < 4.0 * se, "MC {mean} ± {se} vs closed {closed}");
        assert!(closed > 0.1, "test case must not be trivial");
        assert!(kl(&mu_p, &ls_p, &mu_p, &ls_p).abs() < 1e-12, "KL(p‖p) = 0");
    }
}
