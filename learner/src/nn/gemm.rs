//! The three GEMM shapes a dense layer needs, on faer `matmul` with `Par::Seq`: the layers are
//! 64 wide and the machine's other core belongs to an actor or to the other policy's update.
//!
//! docs/design.md §7 Trap 1: faer's x86 kernels can return with the upper halves of the AVX
//! registers dirty, and the SSE code the compiler emits for the loops that follow (activations,
//! Adam) then pays a state-transition penalty on CPUs that have one. Every wrapper therefore ends with
//! `_mm256_zeroupper()` when the CPU has AVX. The switch exists only so the benchmark can
//! measure with and without (see `bench/results/ppo-update.json`); it defaults to on.

use faer::{linalg::matmul::matmul, Accum, MatMut, MatRef, Par};
use std::sync::atomic::{AtomicBool, Ordering};

static ZEROUPPER: AtomicBool = AtomicBool::new(true);

/// Turn the post-GEMM `vzeroupper` on or off (process-wide). For benchmarking only.
pub fn set_zeroupper(on: bool) {
    ZEROUPPER.store(on, Ordering::Relaxed);
}

/// Whether the post-GEMM `vzeroupper` is on.
pub fn zeroupper_enabled() -> bool {
    ZEROUPPER.load(Ordering::Relaxed)
}

#[inline]
fn after_gemm() {
    #[cfg(target_arch = "x86_64")]
    {
        if ZEROUPPER.load(Ordering::Relaxed) && std::arch::is_x86_feature_detected!("avx") {
            // SAFETY: the instruction exists when the CPU reports AVX, checked just above; it
            // only clears the upper register halves, which no live Rust value occupies here.
            unsafe { std::arch::x86_64::_mm256_zeroupper() };
        }
    }
}

/// `y(b×o) = x(b×i) · wᵀ` with w row-major `(o, i)`.
pub(crate) fn x_wt(y: &mut [f32], x: &[f32], w: &[f32], b: usize, i: usize, o: usize) {
    debug_assert!(y.len() == b * o && x.len() == b * i && w.len() == o * i);
    let dst = MatMut::from_row_major_slice_mut(y, b, o);
    let lhs = MatRef::from_row_major_slice(x, b, i);
    let rhs = MatRef::from_row_major_slice(w, o, i).transpose();
    matmul(dst, Accum::Replace, lhs, rhs, 1.0f32, Par::Seq);
    after_gemm();
}

/// `dw(o×i) = dzᵀ · x` with dz `(b, o)` and x `(b, i)`, overwriting dw.
pub(crate) fn dzt_x(dw: &mut [f32], dz: &[f32], x: &[f32], b: usize, i: usize, o: usize) {
    debug_assert!(dw.len() == o * i && dz.len() == b * o && x.len() == b * i);
    let dst = MatMut::from_row_major_slice_mut(dw, o, i);
    let lhs = MatRef::from_row_major_slice(dz, b, o).transpose();
    let rhs = MatRef::from_row_major_slice(x, b, i);
    matmul(dst, Accum::Replace, lhs, rhs, 1.0f32, Par::Seq);
    after_gemm();
}

/// `dx(b×i) = dz(b×o) · w(o×i)`.
pub(crate) fn dz_w(dx: &mut [f32], dz: &[f32], w: &[f32], b: usize, i: usize, o: usize) {
    debug_assert!(dx.len() == b * i && dz.len() == b * o && w.len() == o * i);
    let dst = MatMut::from_row_major_slice_mut(dx, b, i);
    let lhs = MatRef::from_row_major_slice(dz, b, o);
    let rhs = MatRef::from_row_major_slice(w, o, i);
    matmul(dst, Accum::Replace, lhs, rhs, 1.0f32, Par::Seq);
    after_gemm();
}
