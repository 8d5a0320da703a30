//! Orthogonal initialisation as `torch.nn.init.orthogonal_` (what CleanRL's `layer_init` uses):
//! draw A ~ N(0,1) of shape (rows, cols) (transposed if rows < cols), take A = QR, fix the sign
//! ambiguity with Q ← Q · diag(sign(diag R)) so the distribution is Haar, scale by `gain`.

use faer::Mat;
use rand::Rng;
use rand_distr::StandardNormal;

/// A row-major `(rows, cols)` matrix with orthonormal rows (rows ≤ cols) or columns
/// (rows ≥ cols), times `gain`. QR runs in f64 and the result is rounded to f32.
pub fn orthogonal<R: Rng + ?Sized>(rows: usize, cols: usize, gain: f32, rng: &mut R) -> Vec<f32> {
    if rows == 0 || cols == 0 {
        return Vec::new();
    }
    // Work on the tall orientation (m ≥ n) so the thin Q has orthonormal columns.
    let (m, n) = if rows >= cols { (rows, cols) } else { (cols, rows) };
    let a = Mat::<f64>::from_fn(m, n, |_, _| rng.sample::<f64, _>(StandardNormal));
    let qr = a.qr();
    let q = qr.compute_thin_Q();
    let r = qr.thin_R();
    let mut out = vec![0.0f32; rows * cols];
    for j in 0..n {
        let s = if r[(j, j)] < 0.0 { -1.0 } else { 1.0 };
        for i in 0..m {
            let v = (gain as f64 * s * q[(i, j)]) as f32;
            if rows >= cols {
                out[i * cols + j] = v;
            } else {
                out[j * cols + i] = v;
            }
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    /// W Wᵀ = gain² I for wide matrices and Wᵀ W = gain² I for tall ones.
    fn check(rows: usize, cols: usize, gain: f32) {
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        let w = orthogonal(rows, cols, gain, &mut rng);
        let (k, along_rows) = if rows <= cols { (rows, true) } else { (cols, false) };
        let g2 = (gain as f64) * (gain as f64);
        for a in 0..k {
            for b in 0..k {
                let mut dot = 0.0f64;
                if along_rows {
                    for c in 0..cols {
                        dot += w[a * cols + c] as f64 * w[b * cols + c] as f64;
                    }
                } else {
                    for r in 0..rows {
                        dot += w[r * cols + a] as f64 * w[r * cols + b] as f64;
                    }
                }
                let expect = if a == b { g2 } else { 0.0 };
                assert!((dot - expect).abs() < 1e-5 * g2.max(1.0), "{rows}x{cols} ({a},{b}): {dot}");
            }
        }
    }

    #[test]
    fn orthogonal_rows_and_columns() {
        check(64, 17, 2f32.sqrt());
        check(64, 64, 2f32.sqrt());
        check(6, 64, 0.01);
        check(1, 64, 1.0);
        check(3, 3, 1.0);
    }

    #[test]
    fn different_seeds_differ_and_same_seed_repeats() {
        let a = orthogonal(8, 5, 1.0, &mut ChaCha8Rng::seed_from_u64(1));
        let b = orthogonal(8, 5, 1.0, &mut ChaCha8Rng::seed_from_u64(1));
        let c = orthogonal(8, 5, 1.0, &mut ChaCha8Rng::seed_from_u64(2));
        assert_eq!(a, b);
        assert_ne!(a, c);
    }
}
