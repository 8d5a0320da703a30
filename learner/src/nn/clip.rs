//! Global gradient-norm clipping as `torch.nn.utils.clip_grad_norm_`: the L2 norm is taken over
//! ALL parameter tensors together, and every gradient is scaled by
//! `min(1, max_norm / (norm + 1e-6))`. A non-finite norm (a NaN or infinite gradient, or squares
//! beyond f32) leaves the gradients as they are and is returned as it is: torch would scale by
//! NaN or by 0 (∞·0 = NaN), and the caller ([`crate::nn::Optimizer::step`]) skips that step.

/// Σ x² of one tensor: 8 f32 lanes per block of 1024 (so the loop vectorises), blocks summed
/// in f64 (so long tensors lose no precision).
fn sum_sq(g: &[f32]) -> f64 {
    let mut total = 0.0f64;
    for block in g.chunks(1024) {
        let mut acc = [0.0f32; 8];
        let mut it = block.chunks_exact(8);
        for c in &mut it {
            for i in 0..8 {
                acc[i] += c[i] * c[i];
            }
        }
        total += acc.iter().map(|&a| a as f64).sum::<f64>();
        total += it.remainder().iter().map(|&x| (x as f64) * (x as f64)).sum::<f64>();
    }
    total
}

/// L2 norm over several gradient tensors together.
pub fn global_norm(grads: &[&[f32]]) -> f32 {
    grads.iter().map(|g| sum_sq(g)).sum::<f64>().sqrt() as f32
}

/// Scale all gradients in place so their global norm is at most `max_norm`; returns the norm
/// BEFORE clipping (what CleanRL-style logs report). A non-finite norm changes nothing.
pub fn clip_grad_norm(grads: &mut [&mut [f32]], max_norm: f32) -> f32 {
    // Summed here rather than through `global_norm` so the hot path builds no slice list.
    let norm = grads.iter().map(|g| sum_sq(g)).sum::<f64>().sqrt() as f32;
    let coef = max_norm / (norm + 1e-6);
    if norm.is_finite() && coef < 1.0 {
        for g in grads.iter_mut() {
            g.iter_mut().for_each(|x| *x *= coef);
        }
    }
    norm
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn clips_to_max_norm_across_tensors() {
        let mut a = vec![3.0f32, 0.0];
        let mut b = vec![4.0f32];
        let n = clip_grad_norm(&mut [&mut a, &mut b], 0.5);
        assert!((n - 5.0).abs() < 1e-6);
        let after = global_norm(&[&a, &b]);
        assert!((after - 0.5).abs() < 1e-5, "{after}");
        assert!((a[0] / b[0] - 0.75).abs() < 1e-6, "direction kept");
    }

    #[test]
    fn long_tensor_norm_matches_f64() {
        let g: Vec<f32> = (0..10_007).map(|i| ((i as f32) * 0.013).sin()).collect();
        let exact = g.iter().map(|&x| (x as f64).powi(2)).sum::<f64>().sqrt();
        assert!((global_norm(&[&g]) as f64 - exact).abs() < 1e-5 * exact);
    }

    #[test]
    fn a_nan_or_infinite_gradient_is_reported_and_left_unscaled() {
        // Before: NaN < 1 is false, so a NaN norm skipped the clip and Adam took the step; an
        // infinite one scaled by 0 and wrote ∞·0 = NaN into the gradients.
        let mut a = vec![3.0f32, f32::NAN];
        assert!(clip_grad_norm(&mut [&mut a], 0.5).is_nan());
        assert_eq!(a[0], 3.0);
        let mut b = vec![3.0f32, f32::INFINITY];
        assert_eq!(clip_grad_norm(&mut [&mut b], 0.5), f32::INFINITY);
        assert_eq!(b, vec![3.0, f32::INFINITY], "no ∞·0 = NaN written");
    }

    #[test]
    fn leaves_small_gradients_alone() {
        let mut a = vec![0.1f32, 0.2];
        let n = clip_grad_norm(&mut [&mut a], 0.5);
        assert!(n < 0.5);
        assert_eq!(a, vec![0.1, 0.2]);
    }
}
