//! Activations and their derivatives, expressed through the layer OUTPUT y so backward needs
//! no pre-activation buffer: tanh' = 1 − y², relu' = 𝟙(y > 0), identity' = 1.
//!
//! tanh uses a rational approximation instead of libm `tanhf` (docs/design.md §7 Trap 2: libm tanhf is
//! a scalar call that dominated the step). The approximation (Eigen's `ptanh_float` minimax
//! rational 13/6) has no branches besides the clamp, so the loop auto-vectorises. Measured
//! maximum absolute error against f64 tanh over [−12, 12]: 3.5e-7, asserted
//! < 1e-6 in `tests::tanh_fast_max_error`. The Python actor's numpy forward uses exact tanh;
//! 4e-7 per activation is far inside the golden-vector tolerance (docs/design.md §7 Trap 2).

use serde::{Deserialize, Serialize};

/// Elementwise activation of a dense layer.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Activation {
    Identity,
    Tanh,
    Relu,
}

impl Activation {
    /// Stable lowercase name, used in safetensors metadata and layer export.
    pub fn name(self) -> &'static str {
        match self {
            Activation::Identity => "identity",
            Activation::Tanh => "tanh",
            Activation::Relu => "relu",
        }
    }

    /// Inverse of [`Activation::name`].
    pub fn from_name(s: &str) -> Option<Self> {
        match s {
            "identity" => Some(Activation::Identity),
            "tanh" => Some(Activation::Tanh),
            "relu" => Some(Activation::Relu),
            _ => None,
        }
    }

    /// In place: `v ← act(v)`.
    #[inline]
    pub fn apply(self, v: &mut [f32]) {
        match self {
            Activation::Identity => {}
            Activation::Tanh => v.iter_mut().for_each(|x| *x = tanh_fast(*x)),
            Activation::Relu => v.iter_mut().for_each(|x| *x = x.max(0.0)),
        }
    }

    /// In place on a `(rows, bias.len())` buffer: `y ← act(y + b)` row by row, in one pass
    /// (the layer's bias add fused with its activation).
    #[inline]
    pub fn apply_bias(self, y: &mut [f32], bias: &[f32]) {
        debug_assert!(!bias.is_empty() && y.len() % bias.len() == 0);
        let rows = y.chunks_exact_mut(bias.len());
        match self {
            Activation::Identity => rows.for_each(|r| r.iter_mut().zip(bias).for_each(|(v, &b)| *v += b)),
            Activation::Tanh => rows.for_each(|r| r.iter_mut().zip(bias).for_each(|(v, &b)| *v = tanh_fast(*v + b))),
            Activation::Relu => rows.for_each(|r| r.iter_mut().zip(bias).for_each(|(v, &b)| *v = (*v + b).max(0.0))),
        }
    }

    /// `dz ← dy ⊙ act'(·)`, with the derivative written through the output `y`.
    #[inline]
    pub fn backward(self, y: &[f32], dy: &[f32], dz: &mut [f32]) {
        debug_assert!(y.len() == dy.len() && dy.len() == dz.len());
        match self {
            Activation::Identity => dz.copy_from_slice(dy),
            Activation::Tanh => {
                for ((z, &g), &o) in dz.iter_mut().zip(dy).zip(y) {
                    *z = g * (1.0 - o * o);
                }
            }
            Activation::Relu => {
                for ((z, &g), &o) in dz.iter_mut().zip(dy).zip(y) {
                    *z = if o > 0.0 { g } else { 0.0 };
                }
            }
        }
    }
}

/// Rational approximation of tanh for f32 (Eigen `ptanh_float`): odd polynomial of degree 13
/// over even polynomial of degree 6, on x clamped to ±7.905311 where tanh rounds to ±1 in f32.
#[inline(always)]
pub fn tanh_fast(x: f32) -> f32 {
    const CLAMP: f32 = 7.905_311;
    const A1: f32 = 4.893_524_6e-3;
    const A3: f32 = 6.372_619_3e-4;
    const A5: f32 = 1.485_722_4e-5;
    const A7: f32 = 5.122_297e-8;
    const A9: f32 = -8.604_672e-11;
    const A11: f32 = 2.000_188e-13;
    const A13: f32 = -2.760_768_5e-16;
    const B0: f32 = 4.893_525e-3;
    const B2: f32 = 2.268_434_6e-3;
    const B4: f32 = 1.185_347_1e-4;
    const B6: f32 = 1.198_258_4e-6;
    // Plain multiply-adds, not `f32::mul_add`: without a target FMA feature that is a libm
    // call per operation and blocks vectorisation. Estrin's scheme (powers x², x⁴, x⁸ and
    // independent pairs) instead of Horner shortens the dependency chain: measured ≈ 20 % faster
    // here, same coefficients. `clamp` keeps NaN as NaN, so a diverged network stays visible.
    let x = x.clamp(-CLAMP, CLAMP);
    let x2 = x * x;
    let x4 = x2 * x2;
    let x8 = x4 * x4;
    let p = (A1 + A3 * x2) + (A5 + A7 * x2) * x4 + ((A9 + A11 * x2) + A13 * x4) * x8;
    let q = (B0 + B2 * x2) + (B4 + B6 * x2) * x4;
    x * p / q
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Measured here: max |tanh_fast(x) − tanh(x)| over a dense grid on [−12, 12] (and the
    /// f32 neighbourhood of 0) is below 1e-6; the test prints the measured figure.
    #[test]
    fn tanh_fast_max_error() {
        let mut max_err = 0.0f64;
        let mut worst = 0.0f32;
        let n = 2_000_000;
        for i in 0..=n {
            let x = -12.0 + 24.0 * (i as f64) / (n as f64);
            let xf = x as f32;
            let err = (tanh_fast(xf) as f64 - (xf as f64).tanh()).abs();
            if err > max_err {
                max_err = err;
                worst = xf;
            }
        }
        for &x in &[0.0f32, 1e-30, -1e-30, 1e-7, -1e-7, f32::MIN_POSITIVE, 1e-3, 100.0, -100.0] {
            let err = (tanh_fast(x) as f64 - (x as f64).tanh()).abs();
            max_err = max_err.max(err);
        }
        eprintln!("tanh_fast max abs error = {max_err:.3e} at x = {worst}");
        assert!(max_err < 1e-6, "tanh_fast max error {max_err:e} at {worst}");
        assert_eq!(tanh_fast(0.0), 0.0);
        assert!(tanh_fast(f32::NAN).is_nan(), "NaN propagates");
        assert!((tanh_fast(-0.5) + tanh_fast(0.5)).abs() == 0.0, "odd symmetry");
    }

    #[test]
    fn derivatives_through_output() {
        let pre = [-2.0f32, -0.3, 0.0, 0.4, 3.0];
        let dy = [1.0f32; 5];
        for act in [Activation::Tanh, Activation::Relu, Activation::Identity] {
            let mut y = pre;
            act.apply(&mut y);
            let mut dz = [0.0f32; 5];
            act.backward(&y, &dy, &mut dz);
            for i in 0..5 {
                let h = 1e-3f32;
                let mut a = [pre[i] + h];
                let mut b = [pre[i] - h];
                act.apply(&mut a);
                act.apply(&mut b);
                let fd = (a[0] - b[0]) / (2.0 * h);
                if act == Activation::Relu && pre[i] == 0.0 {
                    continue; // kink
                }
                assert!((fd - dz[i]).abs() < 2e-3, "{act:?} at {}: fd {fd} vs {}", pre[i], dz[i]);
            }
        }
    }

    #[test]
    fn names_round_trip() {
        for a in [Activation::Tanh, Activation::Relu, Activation::Identity] {
            assert_eq!(Activation::from_name(a.name()), Some(a));
        }
        assert_eq!(Activation::from_name("gelu"), None);
    }
}
