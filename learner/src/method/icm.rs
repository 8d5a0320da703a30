//! Intrinsic Curiosity Module (Pathak et al. 2017; the paper's §IV-C, Eq. 1 and 4), the source
//! of πe's reward (docs/design.md §2 "ICM").
//!
//! For a transition (s, a, s') with s, s' normalised observations and a the action the env
//! executed (clipped to its bounds, mapped to [−1, 1]):
//! ```text
//! φ = enc(s), φ' = enc(s')                       encoder          obs → hidden → F
//! φ̂' = fwd([φ, a])                               forward model    F + A → hidden → F
//! â  = inv([φ, φ'])                              inverse model    2F → hidden → A
//! L_fwd = mean_n ½‖φ̂' − φ'‖²
//! L_inv = mean_n (1/A)‖â − a‖²                   (mean squared action error)
//! L     = (1 − β)·L_inv + β·L_fwd
//! r_i   = η/2 · ‖φ̂' − φ'‖²                       (intrinsic reward, per transition)
//! ```
//! With `forward_target_grad = false` (the default) the forward loss does not reach the encoder
//! through its target φ': otherwise the encoder can shrink φ' until it is trivially predictable,
//! and the curiosity signal collapses (bench/results/icm-stopgrad.json measures both settings).
//! All three networks are tanh MLPs trained together by one Adam with global-norm clipping.

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::Serialize;

use crate::config::IcmConfig;
use crate::nn::{
    self, io, load_tensors, save_tensors, Activation, AdamConfig, Flow, Minibatches, Mlp, MlpError, MlpWork, Optimizer,
    TensorIoError,
};

#[derive(Debug, thiserror::Error)]
pub enum IcmError {
    #[error("ICM batch field {what}: length {got}, expected {expected}")]
    Shape { what: &'static str, got: usize, expected: usize },
    #[error("ICM batch field {0} holds a non-finite value")]
    NonFinite(&'static str),
    #[error(transparent)]
    Mlp(#[from] MlpError),
    #[error(transparent)]
    Io(#[from] TensorIoError),
}

/// n transitions, row-major: `obs`, `next_obs` (n, D) normalised, `actions` (n, A) in [−1, 1].
#[derive(Clone, Copy, Debug)]
pub struct IcmBatch<'a> {
    pub obs: &'a [f32],
    pub next_obs: &'a [f32],
    pub actions: &'a [f32],
}

impl IcmBatch<'_> {
    fn validate(&self, d: usize, a: usize) -> Result<usize, IcmError> {
        let n = self.actions.len() / a.max(1);
        for (what, x, want) in
            [("obs", self.obs, n * d), ("next_obs", self.next_obs, n * d), ("actions", self.actions, n * a)]
        {
            if x.len() != want || n == 0 {
                return Err(IcmError::Shape { what, got: x.len(), expected: want.max(a) });
            }
            if x.iter().any(|v| !v.is_finite()) {
                return Err(IcmError::NonFinite(what));
            }
        }
        Ok(n)
    }
}

/// The three networks.
#[derive(Clone, Debug, PartialEq)]
pub struct IcmModel {
    pub encoder: Mlp,
    pub forward: Mlp,
    pub inverse: Mlp,
}

/// Gradients with the layout of [`IcmModel`]'s parameters.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct IcmGrads {
    pub encoder: Vec<f32>,
    pub forward: Vec<f32>,
    pub inverse: Vec<f32>,
}

/// Loss terms of one minibatch.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize)]
pub struct IcmLoss {
    pub loss: f64,
    pub forward_loss: f64,
    pub inverse_loss: f64,
}

/// Reusable buffers (no allocation per minibatch once sized).
#[derive(Clone, Debug, Default)]
pub struct IcmWork {
    enc: MlpWork,
    fwd: MlpWork,
    inv: MlpWork,
    /// [s; s'] stacked, so one encoder pass (and one backward) serves both.
    both: Vec<f32>,
    fwd_in: Vec<f32>,
    inv_in: Vec<f32>,
    d_pred: Vec<f32>,
    d_ahat: Vec<f32>,
    d_fwd_in: Vec<f32>,
    d_inv_in: Vec<f32>,
    d_phi: Vec<f32>,
    gather: [Vec<f32>; 3],
}

impl IcmModel {
    pub fn new(obs_dim: usize, act_dim: usize, cfg: &IcmConfig, seed: u64) -> Result<IcmModel, MlpError> {
        let f = cfg.feature_dim;
        let sizes = |i: usize, h: &[usize], o: usize| [&[i][..], h, &[o]].concat();
        let tanh = Activation::Tanh;
        let mut encoder = Mlp::new(&sizes(obs_dim, &cfg.encoder_hidden, f), tanh, Activation::Identity)?;
        let mut forward = Mlp::new(&sizes(f + act_dim, &cfg.model_hidden, f), tanh, Activation::Identity)?;
        let mut inverse = Mlp::new(&sizes(2 * f, &cfg.model_hidden, act_dim), tanh, Activation::Identity)?;
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        for m in [&mut encoder, &mut forward, &mut inverse] {
            m.init_orthogonal(2f32.sqrt(), 1.0, &mut rng);
        }
        Ok(IcmModel { encoder, forward, inverse })
    }

    pub fn obs_dim(&self) -> usize {
        self.encoder.in_dim()
    }

    pub fn act_dim(&self) -> usize {
        self.inverse.out_dim()
    }

    pub fn feature_dim(&self) -> usize {
        self.encoder.out_dim()
    }

    pub fn zero_grads(&self) -> IcmGrads {
        IcmGrads {
            encoder: vec![0.0; self.encoder.num_params()],
            forward: vec![0.0; self.forward.num_params()],
            inverse: vec![0.0; self.inverse.num_params()],
        }
    }

    /// Forward pass of all three networks on `n` transitions; φ and φ' (stacked), φ̂' and â stay
    /// in the work caches for the backward pass and are read back with [`MlpWork::output`].
    fn run(&self, b: &IcmBatch<'_>, n: usize, work: &mut IcmWork) -> Result<(), IcmError> {
        let (f, a) = (self.feature_dim(), self.act_dim());
        work.both.clear();
        work.both.extend_from_slice(b.obs);
        work.both.extend_from_slice(b.next_obs);
        let phis = self.encoder.forward(&work.both, 2 * n, &mut work.enc)?;
        let (phi, phi_next) = phis.split_at(n * f);
        work.fwd_in.clear();
        work.inv_in.clear();
        for i in 0..n {
            work.fwd_in.extend_from_slice(&phi[i * f..(i + 1) * f]);
            work.fwd_in.extend_from_slice(&b.actions[i * a..(i + 1) * a]);
            work.inv_in.extend_from_slice(&phi[i * f..(i + 1) * f]);
            work.inv_in.extend_from_slice(&phi_next[i * f..(i + 1) * f]);
        }
        self.forward.forward(&work.fwd_in, n, &mut work.fwd)?;
        self.inverse.forward(&work.inv_in, n, &mut work.inv)?;
        Ok(())
    }

    /// Intrinsic rewards η/2‖φ̂(s') − φ(s')‖² of `n` transitions.
    pub fn rewards(&self, b: &IcmBatch<'_>, eta: f32, work: &mut IcmWork) -> Result<Vec<f32>, IcmError> {
        let n = b.validate(self.obs_dim(), self.act_dim())?;
        let f = self.feature_dim();
        self.run(b, n, work)?;
        let (phi_next, pred) = (&work.enc.output()[n * f..], work.fwd.output());
        Ok((0..n)
            .map(|i| {
                let e: f32 = pred[i * f..(i + 1) * f]
                    .iter()
                    .zip(&phi_next[i * f..(i + 1) * f])
                    .map(|(p, t)| (p - t) * (p - t))
                    .sum();
                0.5 * eta * e
            })
            .collect())
    }
}

/// L and ∂L/∂θ for one minibatch; OVERWRITES `grads`.
pub fn loss_and_grad(
    m: &IcmModel,
    b: &IcmBatch<'_>,
    cfg: &IcmConfig,
    work: &mut IcmWork,
    grads: &mut IcmGrads,
) -> Result<IcmLoss, IcmError> {
    let n = b.validate(m.obs_dim(), m.act_dim())?;
    let (f, a) = (m.feature_dim(), m.act_dim());
    let beta = cfg.beta;
    m.run(b, n, work)?;
    let IcmWork { enc, fwd, inv, both, fwd_in, inv_in, d_pred, d_ahat, d_fwd_in, d_inv_in, d_phi, .. } = work;
    let (phi_next, pred, ahat) = (&enc.output()[n * f..], fwd.output(), inv.output());
    // Forward loss: ½‖φ̂' − φ'‖² averaged; its gradient wrt φ̂' and (optionally) the target φ'.
    d_pred.resize(n * f, 0.0);
    d_phi.clear();
    d_phi.resize(2 * n * f, 0.0);
    let mut lf = 0.0f64;
    let gf = beta / n as f32;
    for i in 0..n * f {
        let e = pred[i] - phi_next[i];
        lf += 0.5 * (e * e) as f64;
        d_pred[i] = gf * e;
        if cfg.forward_target_grad {
            d_phi[n * f + i] = -gf * e;
        }
    }
    // Inverse loss: (1/A)‖â − a‖² averaged.
    d_ahat.resize(n * a, 0.0);
    let mut li = 0.0f64;
    let gi = (1.0 - beta) * 2.0 / (n * a) as f32;
    for i in 0..n * a {
        let e = ahat[i] - b.actions[i];
        li += (e * e) as f64;
        d_ahat[i] = gi * e;
    }
    let (forward_loss, inverse_loss) = (lf / n as f64, li / (n * a) as f64);

    d_fwd_in.resize(n * (f + a), 0.0);
    d_inv_in.resize(n * 2 * f, 0.0);
    m.forward.backward(fwd_in, d_pred, fwd, &mut grads.forward, Some(d_fwd_in))?;
    m.inverse.backward(inv_in, d_ahat, inv, &mut grads.inverse, Some(d_inv_in))?;
    // Route the models' input gradients back to φ (rows 0..n) and φ' (rows n..2n).
    for i in 0..n {
        let dphi = &mut d_phi[i * f..(i + 1) * f];
        let from_fwd = &d_fwd_in[i * (f + a)..i * (f + a) + f];
        let from_inv = &d_inv_in[i * 2 * f..i * 2 * f + f];
        for j in 0..f {
            dphi[j] += from_fwd[j] + from_inv[j];
        }
        let dnext = &mut d_phi[(n + i) * f..(n + i + 1) * f];
        for (d, &g) in dnext.iter_mut().zip(&d_inv_in[i * 2 * f + f..(i + 1) * 2 * f]) {
            *d += g;
        }
    }
    m.encoder.backward(both, d_phi, enc, &mut grads.encoder, None)?;
    Ok(IcmLoss { loss: (1.0 - beta as f64) * inverse_loss + beta as f64 * forward_loss, forward_loss, inverse_loss })
}

/// Statistics of one [`Icm::train`]: means over its minibatches.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize)]
pub struct IcmStats {
    pub forward_loss: f64,
    pub inverse_loss: f64,
    pub grad_norm: f64,
    pub minibatches: usize,
}

/// The ICM with its optimiser, shuffle RNG and buffers.
#[derive(Clone, Debug)]
pub struct Icm {
    pub model: IcmModel,
    pub cfg: IcmConfig,
    /// Adam over three groups: encoder, forward model, inverse model.
    opt: Optimizer,
    minibatches: Minibatches,
    grads: IcmGrads,
    work: IcmWork,
}

impl Icm {
    pub fn new(obs_dim: usize, act_dim: usize, cfg: IcmConfig, seed: u64) -> Result<Icm, IcmError> {
        let model = IcmModel::new(obs_dim, act_dim, &cfg, seed)?;
        let sizes = [model.encoder.num_params(), model.forward.num_params(), model.inverse.num_params()];
        Ok(Icm {
            grads: model.zero_grads(),
            opt: Optimizer::new(AdamConfig { lr: cfg.learning_rate, ..AdamConfig::default() }, &sizes),
            minibatches: Minibatches::new(ChaCha8Rng::seed_from_u64(seed ^ 0x4943_4d5f_5348_5546)),
            work: IcmWork::default(),
            model,
            cfg,
        })
    }

    pub fn shuffle_rng(&self) -> &ChaCha8Rng {
        self.minibatches.rng()
    }

    pub fn set_shuffle_rng(&mut self, rng: ChaCha8Rng) {
        self.minibatches.set_rng(rng);
    }

    /// `epochs` passes over a shuffle of the batch in minibatches of `minibatch_size`.
    pub fn train(&mut self, b: &IcmBatch<'_>) -> Result<IcmStats, IcmError> {
        let (d, a) = (self.model.obs_dim(), self.model.act_dim());
        let n = b.validate(d, a)?;
        let mut gather = std::mem::take(&mut self.work.gather);
        let mut stats = IcmStats::default();
        let (model, cfg, opt, work, grads) =
            (&mut self.model, &self.cfg, &mut self.opt, &mut self.work, &mut self.grads);
        let result = self.minibatches.run(n, cfg.epochs, cfg.minibatch_size, |rows, _| {
            nn::gather(&mut gather, [(b.obs, d), (b.next_obs, d), (b.actions, a)], rows);
            let [obs, next_obs, actions] = &gather;
            let l = loss_and_grad(model, &IcmBatch { obs, next_obs, actions }, cfg, work, grads)?;
            let norm = opt.step(
                &mut [model.encoder.params_mut(), model.forward.params_mut(), model.inverse.params_mut()],
                &mut [&mut grads.encoder, &mut grads.forward, &mut grads.inverse],
                cfg.max_grad_norm,
            );
            stats.forward_loss += l.forward_loss;
            stats.inverse_loss += l.inverse_loss;
            stats.grad_norm += norm as f64;
            stats.minibatches += 1;
            Ok::<_, IcmError>(Flow::Continue)
        });
        self.work.gather = gather;
        result?;
        let m = stats.minibatches.max(1) as f64;
        stats.forward_loss /= m;
        stats.inverse_loss /= m;
        stats.grad_norm /= m;
        Ok(stats)
    }

    /// The optimiser steps refused for non-finite gradients.
    pub fn skipped(&self) -> nn::Skipped {
        self.opt.skipped()
    }

    /// Intrinsic rewards of a batch (η from the config).
    pub fn rewards(&mut self, b: &IcmBatch<'_>) -> Result<Vec<f32>, IcmError> {
        self.model.rewards(b, self.cfg.eta, &mut self.work)
    }

    /// Root mean square of the features φ of the last [`Icm::rewards`] batch: a collapsing
    /// encoder shows here first (the forward error, and with it the reward, shrinks with it).
    pub fn feature_rms(&self) -> f64 {
        let phi = self.work.enc.output();
        (phi.iter().map(|&x| (x as f64) * (x as f64)).sum::<f64>() / phi.len().max(1) as f64).sqrt()
    }

    fn named<'a>(&self, e: &'a [f32], f: &'a [f32], i: &'a [f32]) -> Vec<(String, Vec<usize>, &'a [f32])> {
        let m = &self.model;
        let mut t = m.encoder.named("encoder", e);
        t.extend(m.forward.named("forward", f));
        t.extend(m.inverse.named("inverse", i));
        t
    }

    /// Parameters and Adam state (`adam.m.<name>`, `adam.v.<name>`, metadata `adam_t`).
    pub fn to_safetensors(&self) -> Result<Vec<u8>, TensorIoError> {
        let m = &self.model;
        let mut t = self.named(m.encoder.params(), m.forward.params(), m.inverse.params());
        t.extend(self.opt.moment_tensors(|g| self.named(g[0], g[1], g[2])));
        let mut meta = self.opt.metadata();
        meta.insert("feature_dim".to_string(), m.feature_dim().to_string());
        save_tensors(&t, meta)
    }

    /// Restores what [`Icm::to_safetensors`] wrote into an ICM of the same architecture; on error
    /// nothing is changed.
    pub fn load_safetensors(&mut self, bytes: &[u8]) -> Result<(), IcmError> {
        let (mut map, meta) = load_tensors(bytes)?;
        let mut model = self.model.clone();
        let read = |m: &IcmModel, map: &mut io::TensorMap, pre: &str| -> Result<Vec<Vec<f32>>, TensorIoError> {
            let mut groups = Vec::with_capacity(3);
            for (name, net) in [("encoder", &m.encoder), ("forward", &m.forward), ("inverse", &m.inverse)] {
                let mut flat = vec![0.0; net.num_params()];
                net.load_named(&format!("{pre}{name}"), map, &mut flat)?;
                groups.push(flat);
            }
            Ok(groups)
        };
        let params = read(&model, &mut map, "")?;
        for (net, p) in [&mut model.encoder, &mut model.forward, &mut model.inverse].into_iter().zip(params) {
            net.params_mut().copy_from_slice(&p);
        }
        let opt = self.opt.read(&meta, |pre| read(&model, &mut map, pre))?;
        self.model = model;
        self.opt = opt;
        Ok(())
    }
}

#[cfg(test)]
mod tests;
