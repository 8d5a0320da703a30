//! Multi-layer perceptron of dense layers `y = act(x · Wᵀ + b)`, with forward activations cached
//! in an [`MlpWork`] and a backward pass giving gradients wrt parameters and (optionally) input.
//!
//! All parameters live in one flat `Vec<f32>` — per layer W (row-major out×in) then b — and a
//! gradient buffer has exactly the same layout, so Adam, clipping and I/O see one tensor per
//! layer part without copying. Work buffers are grown on demand and then reused: a steady
//! minibatch size allocates nothing after the first call.

use super::{activation::Activation, gemm, init::orthogonal, io};
use rand::Rng;

#[derive(Debug, thiserror::Error, PartialEq)]
pub enum MlpError {
    #[error("an MLP needs at least an input and an output size, all > 0; got {0:?}")]
    Sizes(Vec<usize>),
    #[error("{what}: length {got}, expected {expected}")]
    Len { what: &'static str, got: usize, expected: usize },
    #[error("layer {0} does not exist")]
    NoLayer(usize),
}

fn check_len(what: &'static str, got: usize, expected: usize) -> Result<(), MlpError> {
    if got == expected {
        Ok(())
    } else {
        Err(MlpError::Len { what, got, expected })
    }
}

#[derive(Clone, Debug, PartialEq)]
struct LayerSpec {
    in_dim: usize,
    out_dim: usize,
    activation: Activation,
    w_off: usize,
    b_off: usize,
}

/// One layer as it is exported (wire format: W out×in row-major, then b).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct LayerView<'a> {
    pub in_dim: usize,
    pub out_dim: usize,
    pub activation: Activation,
    pub weight: &'a [f32],
    pub bias: &'a [f32],
}

#[derive(Clone, Debug, PartialEq)]
pub struct Mlp {
    layers: Vec<LayerSpec>,
    params: Vec<f32>,
}

/// Reusable buffers for forward/backward at some batch size.
#[derive(Clone, Debug, Default)]
pub struct MlpWork {
    batch: usize,
    /// Output of every layer, `(batch, out_dim)`.
    acts: Vec<Vec<f32>>,
    ga: Vec<f32>,
    gb: Vec<f32>,
}

impl MlpWork {
    /// The output `(batch, out_dim)` of the last forward run with this work.
    pub fn output(&self) -> &[f32] {
        self.acts.last().map_or(&[], |a| a.as_slice())
    }
}

impl Mlp {
    /// Layers `sizes[0] → sizes[1] → … → sizes[n]`, `hidden` activation on every layer but the
    /// last, `output` on the last. Parameters start at zero: call [`Mlp::init_orthogonal`].
    pub fn new(sizes: &[usize], hidden: Activation, output: Activation) -> Result<Self, MlpError> {
        if sizes.len() < 2 || sizes.contains(&0) {
            return Err(MlpError::Sizes(sizes.to_vec()));
        }
        let mut layers = Vec::with_capacity(sizes.len() - 1);
        let mut off = 0;
        for (l, w) in sizes.windows(2).enumerate() {
            let activation = if l + 2 == sizes.len() { output } else { hidden };
            layers.push(LayerSpec { in_dim: w[0], out_dim: w[1], activation, w_off: off, b_off: off + w[0] * w[1] });
            off += w[0] * w[1] + w[1];
        }
        Ok(Mlp { layers, params: vec![0.0; off] })
    }

    /// CleanRL `layer_init`: orthogonal weights with `hidden_gain` on hidden layers and
    /// `output_gain` on the last layer, biases 0.
    pub fn init_orthogonal<R: Rng + ?Sized>(&mut self, hidden_gain: f32, output_gain: f32, rng: &mut R) {
        let n = self.layers.len();
        for l in 0..n {
            let s = self.layers[l].clone();
            let gain = if l + 1 == n { output_gain } else { hidden_gain };
            let w = orthogonal(s.out_dim, s.in_dim, gain, rng);
            self.params[s.w_off..s.b_off].copy_from_slice(&w);
            self.params[s.b_off..s.b_off + s.out_dim].fill(0.0);
        }
    }

    pub fn in_dim(&self) -> usize {
        self.layers[0].in_dim
    }

    pub fn out_dim(&self) -> usize {
        self.layers[self.layers.len() - 1].out_dim
    }

    pub fn num_layers(&self) -> usize {
        self.layers.len()
    }

    pub fn num_params(&self) -> usize {
        self.params.len()
    }

    /// All parameters, flat (per layer: W row-major, then b). Gradients use the same layout.
    pub fn params(&self) -> &[f32] {
        &self.params
    }

    pub fn params_mut(&mut self) -> &mut [f32] {
        &mut self.params
    }

    /// Layer `i` for export.
    pub fn layer(&self, i: usize) -> Option<LayerView<'_>> {
        let s = self.layers.get(i)?;
        Some(LayerView {
            in_dim: s.in_dim,
            out_dim: s.out_dim,
            activation: s.activation,
            weight: &self.params[s.w_off..s.b_off],
            bias: &self.params[s.b_off..s.b_off + s.out_dim],
        })
    }

    pub fn layers(&self) -> impl Iterator<Item = LayerView<'_>> {
        (0..self.layers.len()).filter_map(|i| self.layer(i))
    }

    /// Overwrite layer `i`'s weight (out×in row-major) and bias.
    pub fn set_layer(&mut self, i: usize, weight: &[f32], bias: &[f32]) -> Result<(), MlpError> {
        let s = self.layers.get(i).ok_or(MlpError::NoLayer(i))?.clone();
        check_len("weight", weight.len(), s.in_dim * s.out_dim)?;
        check_len("bias", bias.len(), s.out_dim)?;
        self.params[s.w_off..s.b_off].copy_from_slice(weight);
        self.params[s.b_off..s.b_off + s.out_dim].copy_from_slice(bias);
        Ok(())
    }

    /// Forward pass on `x (batch, in_dim)`; returns the output `(batch, out_dim)`, and keeps every
    /// layer's output in `work` for [`Mlp::backward`].
    pub fn forward<'w>(&self, x: &[f32], batch: usize, work: &'w mut MlpWork) -> Result<&'w [f32], MlpError> {
        check_len("input", x.len(), batch * self.in_dim())?;
        self.prepare(batch, work);
        for (l, s) in self.layers.iter().enumerate() {
            let (before, rest) = work.acts.split_at_mut(l);
            let input: &[f32] = if l == 0 { x } else { &before[l - 1] };
            let y = &mut rest[0][..];
            gemm::x_wt(y, input, &self.params[s.w_off..s.b_off], batch, s.in_dim, s.out_dim);
            s.activation.apply_bias(y, &self.params[s.b_off..s.b_off + s.out_dim]);
        }
        Ok(&work.acts[self.layers.len() - 1])
    }

    /// Backward pass for the forward last run with `work` on the same `x`: given
    /// `dout = ∂L/∂output (batch, out_dim)`, OVERWRITES `grads` (layout of [`Mlp::params`]) with
    /// ∂L/∂params and, if given, `dx (batch, in_dim)` with ∂L/∂x.
    pub fn backward(
        &self,
        x: &[f32],
        dout: &[f32],
        work: &mut MlpWork,
        grads: &mut [f32],
        dx: Option<&mut [f32]>,
    ) -> Result<(), MlpError> {
        // The batch is the one of the cached forward; a mismatching x or dout means the cache
        // belongs to another call.
        let b = work.batch;
        check_len("input (batch of the cached forward)", x.len(), b * self.in_dim())?;
        check_len("dout (batch of the cached forward)", dout.len(), b * self.out_dim())?;
        check_len("grads", grads.len(), self.params.len())?;
        if let Some(d) = &dx {
            check_len("dx", d.len(), b * self.in_dim())?;
        }
        let MlpWork { acts, ga, gb, .. } = work;
        let n = self.layers.len();
        let last = &self.layers[n - 1];
        last.activation.backward(&acts[n - 1], dout, &mut ga[..b * last.out_dim]);
        let mut dx = dx;
        for l in (0..n).rev() {
            let s = &self.layers[l];
            let input: &[f32] = if l == 0 { x } else { &acts[l - 1] };
            let dz = &ga[..b * s.out_dim];
            let (gw, gbias) = grads[s.w_off..s.b_off + s.out_dim].split_at_mut(s.in_dim * s.out_dim);
            gemm::dzt_x(gw, dz, input, b, s.in_dim, s.out_dim);
            gbias.fill(0.0);
            for row in dz.chunks_exact(s.out_dim) {
                gbias.iter_mut().zip(row).for_each(|(g, &d)| *g += d);
            }
            let w = &self.params[s.w_off..s.b_off];
            if l > 0 {
                let dprev = &mut gb[..b * s.in_dim];
                gemm::dz_w(dprev, dz, w, b, s.in_dim, s.out_dim);
                let prev = &self.layers[l - 1];
                prev.activation.backward(&acts[l - 1], dprev, &mut ga[..b * s.in_dim]);
            } else if let Some(d) = dx.as_deref_mut() {
                gemm::dz_w(d, dz, w, b, s.in_dim, s.out_dim);
            }
        }
        Ok(())
    }

    fn prepare(&self, batch: usize, work: &mut MlpWork) {
        work.batch = batch;
        work.acts.resize_with(self.layers.len(), Vec::new);
        let mut widest = self.in_dim();
        for (a, s) in work.acts.iter_mut().zip(&self.layers) {
            a.resize(batch * s.out_dim, 0.0);
            widest = widest.max(s.out_dim);
        }
        if work.ga.len() < batch * widest {
            work.ga.resize(batch * widest, 0.0);
            work.gb.resize(batch * widest, 0.0);
        }
    }

    /// Named tensors `{prefix}.{i}.weight` `(out, in)` and `{prefix}.{i}.bias` `(out)` of any
    /// buffer with the parameter layout (the parameters themselves, or Adam moments).
    pub fn named<'a>(&self, prefix: &str, flat: &'a [f32]) -> Vec<(String, Vec<usize>, &'a [f32])> {
        let mut v = Vec::with_capacity(2 * self.layers.len());
        for (i, s) in self.layers.iter().enumerate() {
            v.push((format!("{prefix}.{i}.weight"), vec![s.out_dim, s.in_dim], &flat[s.w_off..s.b_off]));
            v.push((format!("{prefix}.{i}.bias"), vec![s.out_dim], &flat[s.b_off..s.b_off + s.out_dim]));
        }
        v
    }

    /// Inverse of [`Mlp::named`]: fill `flat` (parameter layout) from a loaded tensor map,
    /// checking every shape.
    pub fn load_named(&self, prefix: &str, map: &mut io::TensorMap, flat: &mut [f32]) -> Result<(), io::TensorIoError> {
        for (i, s) in self.layers.iter().enumerate() {
            let w = io::take(map, &format!("{prefix}.{i}.weight"), &[s.out_dim, s.in_dim])?;
            let b = io::take(map, &format!("{prefix}.{i}.bias"), &[s.out_dim])?;
            flat[s.w_off..s.b_off].copy_from_slice(&w);
            flat[s.b_off..s.b_off + s.out_dim].copy_from_slice(&b);
        }
        Ok(())
    }
}

#[cfg(test)]
#[allow(clippy::needless_range_loop)] // finite differences index several arrays by one parameter
mod tests {
    use super::*;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;
    use rand_distr::{Distribution, Uniform};

    fn rand_vec(n: usize, rng: &mut ChaCha8Rng) -> Vec<f32> {
        let u = Uniform::new(-1.0f32, 1.0).unwrap();
        (0..n).map(|_| u.sample(rng)).collect()
    }

    /// L = Σ c ⊙ mlp(x), accumulated in f64 to keep finite differences clean in f32.
    fn loss(m: &Mlp, x: &[f32], c: &[f32], b: usize, w: &mut MlpWork) -> f64 {
        let y = m.forward(x, b, w).unwrap();
        y.iter().zip(c).map(|(&a, &b)| a as f64 * b as f64).sum()
    }

    /// Central-difference check of ∂L/∂params and ∂L/∂x. Criterion: per element
    /// |fd − an| ≤ 1e-3·max(|fd|, |an|) + 2e-4·‖an‖∞ (the additive part covers f32 round-off of
    /// the differences), and overall ‖fd − an‖ / ‖an‖ < 1e-3.
    fn grad_check(sizes: &[usize], hidden: Activation, out: Activation, seed: u64) {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let mut m = Mlp::new(sizes, hidden, out).unwrap();
        m.init_orthogonal(2f32.sqrt(), 1.0, &mut rng);
        // Nonzero biases so their gradients are exercised away from symmetry.
        for l in 0..m.num_layers() {
            let s = m.layers[l].clone();
            let bias = rand_vec(s.out_dim, &mut rng);
            m.params[s.b_off..s.b_off + s.out_dim].copy_from_slice(&bias);
        }
        let b = 5;
        let x = rand_vec(b * m.in_dim(), &mut rng);
        let c = rand_vec(b * m.out_dim(), &mut rng);
        let mut w = MlpWork::default();
        let _ = loss(&m, &x, &c, b, &mut w);
        let mut g = vec![0.0; m.num_params()];
        let mut dx = vec![0.0; x.len()];
        m.backward(&x, &c, &mut w, &mut g, Some(&mut dx)).unwrap();

        let h = 1e-2f32;
        let mut fd_p = vec![0.0f64; g.len()];
        for i in 0..g.len() {
            let mut mp = m.clone();
            mp.params[i] += h;
            let lp = loss(&mp, &x, &c, b, &mut w);
            mp.params[i] -= 2.0 * h;
            let lm = loss(&mp, &x, &c, b, &mut w);
            fd_p[i] = (lp - lm) / (2.0 * h as f64);
        }
        let mut fd_x = vec![0.0f64; x.len()];
        for i in 0..x.len() {
            let mut xp = x.clone();
            xp[i] += h;
            let lp = loss(&m, &xp, &c, b, &mut w);
            xp[i] -= 2.0 * h;
            let lm = loss(&m, &xp, &c, b, &mut w);
            fd_x[i] = (lp - lm) / (2.0 * h as f64);
        }
        for (name, an, fd) in [("params", &g, &fd_p), ("input", &dx, &fd_x)] {
            let inf = an.iter().fold(0.0f64, |a, &v| a.max((v as f64).abs()));
            let mut num = 0.0;
            let mut den = 0.0;
            for (i, (&a, &f)) in an.iter().zip(fd.iter()).enumerate() {
                let a = a as f64;
                let tol = 1e-3 * a.abs().max(f.abs()) + 2e-4 * inf;
                assert!((a - f).abs() <= tol, "{sizes:?} {hidden:?} {name}[{i}]: analytic {a} fd {f}");
                num += (a - f).powi(2);
                den += a * a;
            }
            let rel = (num / den).sqrt();
            assert!(rel < 1e-3, "{sizes:?} {hidden:?} {name}: relative error {rel:e}");
        }
    }

    #[test]
    fn gradcheck_dense_layers() {
        // Single layers: identity, tanh, relu.
        grad_check(&[4, 3], Activation::Tanh, Activation::Identity, 1);
        grad_check(&[4, 3], Activation::Tanh, Activation::Tanh, 2);
        grad_check(&[4, 3], Activation::Tanh, Activation::Relu, 3);
    }

    #[test]
    fn gradcheck_mlps() {
        grad_check(&[5, 8, 7, 3], Activation::Tanh, Activation::Identity, 4);
        grad_check(&[5, 8, 7, 2], Activation::Relu, Activation::Identity, 5);
        grad_check(&[3, 6, 1], Activation::Tanh, Activation::Tanh, 6);
    }

    #[test]
    fn forward_matches_naive_loops() {
        let mut rng = ChaCha8Rng::seed_from_u64(9);
        let mut m = Mlp::new(&[17, 64, 64, 6], Activation::Tanh, Activation::Identity).unwrap();
        m.init_orthogonal(2f32.sqrt(), 0.5, &mut rng);
        let b = 33;
        let x = rand_vec(b * 17, &mut rng);
        let mut w = MlpWork::default();
        let y = m.forward(&x, b, &mut w).unwrap().to_vec();
        let mut h = x.clone();
        for l in m.layers() {
            let mut o = vec![0.0f64; b * l.out_dim];
            for r in 0..b {
                for j in 0..l.out_dim {
                    let mut s = l.bias[j] as f64;
                    for k in 0..l.in_dim {
                        s += l.weight[j * l.in_dim + k] as f64 * h[r * l.in_dim + k] as f64;
                    }
                    o[r * l.out_dim + j] = if l.activation == Activation::Tanh { s.tanh() } else { s };
                }
            }
            h = o.iter().map(|&v| v as f32).collect();
        }
        for (a, e) in y.iter().zip(&h) {
            assert!((a - e).abs() < 1e-5, "{a} vs {e}");
        }
    }

    /// Parameters and Adam moments of a plain MLP through safetensors bytes and back.
    #[test]
    fn safetensors_round_trip_params_and_moments() {
        use crate::nn::{load_tensors, save_tensors, Adam, AdamConfig, AdamMoments};
        let mut rng = ChaCha8Rng::seed_from_u64(4);
        let mut m = Mlp::new(&[3, 5, 2], Activation::Relu, Activation::Identity).unwrap();
        m.init_orthogonal(1.0, 1.0, &mut rng);
        let mut st = AdamMoments::zeros(m.num_params());
        let mut adam = Adam::new(AdamConfig::default());
        adam.begin_step();
        let g = rand_vec(m.num_params(), &mut rng);
        let mut p = m.params().to_vec();
        adam.update(&mut p, &g, &mut st);
        m.params_mut().copy_from_slice(&p);
        let mut t = m.named("enc", m.params());
        t.extend(m.named("adam.m.enc", &st.m));
        t.extend(m.named("adam.v.enc", &st.v));
        let bytes = save_tensors(&t, Default::default()).unwrap();
        let (mut map, _) = load_tensors(&bytes).unwrap();
        let mut back = Mlp::new(&[3, 5, 2], Activation::Relu, Activation::Identity).unwrap();
        let mut flat = vec![0.0; back.num_params()];
        back.load_named("enc", &mut map, &mut flat).unwrap();
        back.params_mut().copy_from_slice(&flat);
        let mut st2 = AdamMoments::zeros(back.num_params());
        back.load_named("adam.m.enc", &mut map, &mut st2.m).unwrap();
        back.load_named("adam.v.enc", &mut map, &mut st2.v).unwrap();
        assert_eq!(back, m);
        assert_eq!(st2, st);
        let other = Mlp::new(&[3, 4, 2], Activation::Relu, Activation::Identity).unwrap();
        let (mut map, _) = load_tensors(&bytes).unwrap();
        let mut f = vec![0.0; other.num_params()];
        assert!(other.load_named("enc", &mut map, &mut f).is_err(), "shape mismatch is an error");
    }

    #[test]
    fn shape_errors_are_results() {
        assert!(Mlp::new(&[3], Activation::Tanh, Activation::Identity).is_err());
        assert!(Mlp::new(&[3, 0, 2], Activation::Tanh, Activation::Identity).is_err());
        let mut m = Mlp::new(&[3, 4, 2], Activation::Tanh, Activation::Identity).unwrap();
        let mut w = MlpWork::default();
        assert!(m.forward(&[0.0; 5], 2, &mut w).is_err());
        assert!(m.set_layer(0, &[0.0; 11], &[0.0; 4]).is_err());
        assert!(m.set_layer(5, &[], &[]).is_err());
        let mut g = vec![0.0; m.num_params()];
        assert!(m.backward(&[0.0; 3], &[0.0; 2], &mut w, &mut g, None).is_err(), "no forward cached");
        m.forward(&[0.0; 6], 2, &mut w).unwrap();
        assert!(m.backward(&[0.0; 6], &[0.0; 2], &mut w, &mut g, None).is_err(), "dout of another batch");
        m.backward(&[0.0; 6], &[0.0; 4], &mut w, &mut g, None).unwrap();
        m.set_layer(1, &[1.0; 8], &[0.5, -0.5]).unwrap();
        let l = m.layer(1).unwrap();
        assert_eq!((l.in_dim, l.out_dim, l.activation), (4, 2, Activation::Identity));
        assert_eq!(l.bias, &[0.5, -0.5]);
    }
}
