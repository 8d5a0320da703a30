//! Random network distillation (Burda et al. 2019), an intrinsic reward for `bonus.kind = "rnd"`
//! (PPO + RND) and for πe under `explore.intrinsic = "rnd"` (docs/design.md §2 "RND").
//!
//! For a transition's next observation s' (normalised with the learner's statistics, then
//! clipped to ±`obs_clip`, as the paper does with its own running statistics):
//! ```text
//! f  = target(s')        fixed, random (orthogonal init, never trained)   obs → hidden → k
//! f̂  = predictor(s')     trained                                         obs → hidden → k
//! L   = Σ_n m_n · (1/k)‖f̂ − f‖² / max(1, Σ_n m_n)   m_n ~ Bernoulli(update_proportion)
//! r_i = (1/k)‖f̂(s') − f(s')‖²
//! ```
//! The error is high on states unlike those the predictor was trained on, and unlike the ICM's
//! it does not depend on the action or on how predictable the dynamics are (the "noisy TV"
//! the paper avoids). ReLU MLPs, one Adam with global-norm clipping over the predictor.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::Serialize;

use crate::config::RndConfig;
use crate::nn::{
    self, io, load_tensors, save_tensors, Activation, AdamConfig, Flow, Minibatches, Mlp, MlpError, MlpWork, Optimizer,
    TensorIoError,
};

#[derive(Debug, thiserror::Error)]
pub enum RndError {
    #[error("RND batch: {got} values are not a whole number of {dim}-dimensional observations")]
    Shape { got: usize, dim: usize },
    #[error("RND batch holds a non-finite observation")]
    NonFinite,
    #[error(transparent)]
    Mlp(#[from] MlpError),
    #[error(transparent)]
    Io(#[from] TensorIoError),
}

/// The two networks.
#[derive(Clone, Debug, PartialEq)]
pub struct RndModel {
    pub target: Mlp,
    pub predictor: Mlp,
}

/// Reusable buffers.
#[derive(Clone, Debug, Default)]
pub struct RndWork {
    target: MlpWork,
    predictor: MlpWork,
    clipped: Vec<f32>,
    d_pred: Vec<f32>,
    gather: [Vec<f32>; 1],
}

/// Statistics of one [`Rnd::train`]: means over its minibatches.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize)]
pub struct RndStats {
    pub loss: f64,
    pub grad_norm: f64,
    /// Share of rows the predictor trained on (≈ `update_proportion`).
    pub trained_share: f64,
    pub minibatches: usize,
}

impl RndModel {
    pub fn new(obs_dim: usize, cfg: &RndConfig, seed: u64) -> Result<RndModel, MlpError> {
        let sizes = |h: &[usize]| [&[obs_dim][..], h, &[cfg.feature_dim]].concat();
        let mut target = Mlp::new(&sizes(&cfg.target_hidden), Activation::Relu, Activation::Identity)?;
        let mut predictor = Mlp::new(&sizes(&cfg.predictor_hidden), Activation::Relu, Activation::Identity)?;
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        for m in [&mut target, &mut predictor] {
            m.init_orthogonal(2f32.sqrt(), 2f32.sqrt(), &mut rng);
        }
        Ok(RndModel { target, predictor })
    }

    pub fn obs_dim(&self) -> usize {
        self.target.in_dim()
    }

    fn rows(&self, x: &[f32]) -> Result<usize, RndError> {
        let d = self.obs_dim();
        if x.is_empty() || x.len() % d != 0 {
            return Err(RndError::Shape { got: x.len(), dim: d });
        }
        if x.iter().any(|v| !v.is_finite()) {
            return Err(RndError::NonFinite);
        }
        Ok(x.len() / d)
    }

    /// Both networks on `x` clipped to ±`clip`; the outputs stay in `work` for the loss.
    fn run(&self, x: &[f32], n: usize, clip: f32, work: &mut RndWork) -> Result<(), RndError> {
        work.clipped.clear();
        work.clipped.extend(x.iter().map(|v| v.clamp(-clip, clip)));
        self.target.forward(&work.clipped, n, &mut work.target)?;
        self.predictor.forward(&work.clipped, n, &mut work.predictor)?;
        Ok(())
    }

    /// r_i = (1/k)‖f̂(s') − f(s')‖² of every row of `next_obs` (normalised).
    pub fn rewards(&self, next_obs: &[f32], clip: f32, work: &mut RndWork) -> Result<Vec<f32>, RndError> {
        let n = self.rows(next_obs)?;
        self.run(next_obs, n, clip, work)?;
        let k = self.target.out_dim();
        let (t, p) = (work.target.output(), work.predictor.output());
        Ok(t.chunks_exact(k).zip(p.chunks_exact(k)).map(|(t, p)| squared_error(t, p) / k as f32).collect())
    }
}

fn squared_error(a: &[f32], b: &[f32]) -> f32 {
    a.iter().zip(b).map(|(x, y)| (x - y) * (x - y)).sum()
}

/// L and ∂L/∂θ_predictor for one minibatch whose rows `mask` selects; OVERWRITES `grads`.
/// Returns the loss (0 when the mask selects nothing, with zero gradients).
pub fn loss_and_grad(
    m: &RndModel,
    x: &[f32],
    mask: &[bool],
    clip: f32,
    work: &mut RndWork,
    grads: &mut [f32],
) -> Result<f64, RndError> {
    let n = m.rows(x)?;
    m.run(x, n, clip, work)?;
    let k = m.target.out_dim();
    let selected = mask.iter().filter(|&&b| b).count();
    let denom = selected.max(1) as f32;
    let (t, p) = (work.target.output(), work.predictor.output());
    work.d_pred.resize(n * k, 0.0);
    let mut loss = 0.0f64;
    for (i, &on) in mask.iter().enumerate().take(n) {
        let rows = i * k..(i + 1) * k;
        if !on {
            work.d_pred[rows].fill(0.0);
            continue;
        }
        loss += (squared_error(&t[rows.clone()], &p[rows.clone()]) / k as f32) as f64;
        for j in rows {
            work.d_pred[j] = 2.0 * (p[j] - t[j]) / (k as f32 * denom);
        }
    }
    m.predictor.backward(&work.clipped, &work.d_pred, &mut work.predictor, grads, None)?;
    Ok(loss / denom as f64)
}

/// RND with the predictor's optimiser, the shuffle (and mask) generator and buffers.
#[derive(Clone, Debug)]
pub struct Rnd {
    pub model: RndModel,
    pub cfg: RndConfig,
    opt: Optimizer,
    minibatches: Minibatches,
    grads: Vec<f32>,
    mask: Vec<bool>,
    work: RndWork,
}

impl Rnd {
    pub fn new(obs_dim: usize, cfg: RndConfig, seed: u64) -> Result<Rnd, RndError> {
        let model = RndModel::new(obs_dim, &cfg, seed)?;
        let size = model.predictor.num_params();
        Ok(Rnd {
            grads: vec![0.0; size],
            opt: Optimizer::new(AdamConfig { lr: cfg.learning_rate, ..AdamConfig::default() }, &[size]),
            minibatches: Minibatches::new(ChaCha8Rng::seed_from_u64(seed ^ 0x524e_445f_5348_5546)),
            mask: Vec::new(),
            work: RndWork::default(),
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

    /// `epochs` passes over a shuffle of `next_obs` in minibatches, each row trained on with
    /// probability `update_proportion` (drawn from the shuffle generator).
    pub fn train(&mut self, next_obs: &[f32]) -> Result<RndStats, RndError> {
        let n = self.model.rows(next_obs)?;
        let d = self.model.obs_dim();
        let mut gather = std::mem::take(&mut self.work.gather);
        let mut stats = RndStats::default();
        let (model, cfg, opt, work, grads, mask) =
            (&mut self.model, &self.cfg, &mut self.opt, &mut self.work, &mut self.grads, &mut self.mask);
        let mut trained = 0usize;
        let result = self.minibatches.run(n, cfg.epochs, cfg.minibatch_size, |rows, rng| {
            nn::gather(&mut gather, [(next_obs, d)], rows);
            mask.clear();
            mask.extend(rows.iter().map(|_| rng.random::<f32>() < cfg.update_proportion));
            trained += mask.iter().filter(|&&b| b).count();
            let loss = loss_and_grad(model, &gather[0], mask, cfg.obs_clip, work, grads)?;
            let norm = opt.step(&mut [model.predictor.params_mut()], &mut [grads.as_mut_slice()], cfg.max_grad_norm);
            stats.loss += loss;
            stats.grad_norm += norm as f64;
            stats.minibatches += 1;
            Ok::<_, RndError>(Flow::Continue)
        });
        self.work.gather = gather;
        let epochs = result?;
        let m = stats.minibatches.max(1) as f64;
        stats.loss /= m;
        stats.grad_norm /= m;
        stats.trained_share = trained as f64 / (n * epochs).max(1) as f64;
        Ok(stats)
    }

    /// Intrinsic rewards of a batch's next observations.
    pub fn rewards(&mut self, next_obs: &[f32]) -> Result<Vec<f32>, RndError> {
        self.model.rewards(next_obs, self.cfg.obs_clip, &mut self.work)
    }

    /// Both networks and the predictor's Adam state (`adam.m.predictor…`, metadata `adam_t`).
    /// The target is saved although it never trains: a resumed run must not depend on
    /// re-drawing it from the seed.
    /// The optimiser steps refused for non-finite gradients.
    pub fn skipped(&self) -> crate::nn::Skipped {
        self.opt.skipped()
    }

    pub fn to_safetensors(&self) -> Result<Vec<u8>, TensorIoError> {
        let m = &self.model;
        let mut t = m.target.named("target", m.target.params());
        t.extend(m.predictor.named("predictor", m.predictor.params()));
        t.extend(self.opt.moment_tensors(|g| m.predictor.named("predictor", g[0])));
        let mut meta = self.opt.metadata();
        meta.insert("feature_dim".to_string(), m.target.out_dim().to_string());
        save_tensors(&t, meta)
    }

    /// Restores what [`Rnd::to_safetensors`] wrote into an RND of the same architecture; on error
    /// nothing is changed.
    pub fn load_safetensors(&mut self, bytes: &[u8]) -> Result<(), RndError> {
        let (mut map, meta) = load_tensors(bytes)?;
        let mut model = self.model.clone();
        let read = |net: &Mlp, map: &mut io::TensorMap, name: &str| -> Result<Vec<f32>, TensorIoError> {
            let mut flat = vec![0.0; net.num_params()];
            net.load_named(name, map, &mut flat)?;
            Ok(flat)
        };
        let target = read(&model.target, &mut map, "target")?;
        let predictor = read(&model.predictor, &mut map, "predictor")?;
        model.target.params_mut().copy_from_slice(&target);
        model.predictor.params_mut().copy_from_slice(&predictor);
        let opt =
            self.opt.read(&meta, |pre| Ok(vec![read(&model.predictor, &mut map, &format!("{pre}predictor"))?]))?;
        self.model = model;
        self.opt = opt;
        Ok(())
    }
}

#[cfg(test)]
mod tests;
