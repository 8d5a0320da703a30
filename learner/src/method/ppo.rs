//! PPO (clipped surrogate, dual-clip, clipped value loss) for one actor-critic, CleanRL
//! `ppo_continuous_action` style: every hyperparameter is in [`PpoConfig`], every equation is
//! written here.
//!
//! For a minibatch of n samples (advantages Â normalised per minibatch when `norm_adv`):
//! ```text
//! r_i      = π_θ(a_i|s_i) / exp(behavior_logp_i)       (behaviour = the policy that acted)
//! Â_i      = (A_i − mean A) / (std A + 1e-8)           (std with n − 1, as torch; n ≥ 2)
//! ℓ_i      = max(−Â_i r_i, −Â_i clip(r_i, 1−ε, 1+ε))   (CleanRL's pg_loss, = −min surrogate)
//! dual     : if Â_i < 0:  ℓ_i ← min(ℓ_i, −c·Â_i)       (objective bounded below by c·Â, c = 3)
//! L_pg     = mean ℓ_i
//! L_v      = ½ mean max((V − R)², (V_old + clip(V − V_old, −ε, ε) − R)²)   (clip_vloss)
//!          = ½ mean (V − R)²                                              (otherwise)
//! H        = mean entropy
//! L        = L_pg − ent_coef·H + vf_coef·L_v
//! approx_kl = mean((r − 1) − log r)        clip_frac = mean(|r − 1| > ε)
//! ```
//! then global gradient-norm clipping to `max_grad_norm` and one Adam step over all parameters
//! (policy MLP, log σ, value MLP) together, as CleanRL's single optimiser does.

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::Serialize;

pub use super::actor_critic::{AcGrads, ActorCritic, PpoError};
use crate::config::PpoConfig;
use crate::nn::{
    self, io, load_tensors, save_tensors, AdamConfig, Flow, Minibatches, Mlp, MlpWork, Optimizer, TensorIoError,
};
use crate::rl::dist;

/// A PPO batch, `N` samples, row-major. `obs` is already normalised.
#[derive(Clone, Copy, Debug)]
pub struct PpoBatch<'a> {
    pub obs: &'a [f32],
    pub actions: &'a [f32],
    pub behavior_logp: &'a [f32],
    pub advantages: &'a [f32],
    pub returns: &'a [f32],
    pub old_values: &'a [f32],
}

impl PpoBatch<'_> {
    /// Number of samples, after checking every field against the model dimensions.
    pub fn validate(&self, obs_dim: usize, act_dim: usize) -> Result<usize, PpoError> {
        let n = self.behavior_logp.len();
        if n == 0 {
            return Err(PpoError::Empty);
        }
        let fields: [(&'static str, &[f32], usize); 6] = [
            ("obs", self.obs, n * obs_dim),
            ("actions", self.actions, n * act_dim),
            ("behavior_logp", self.behavior_logp, n),
            ("advantages", self.advantages, n),
            ("returns", self.returns, n),
            ("old_values", self.old_values, n),
        ];
        for (what, data, expected) in fields {
            if data.len() != expected {
                return Err(PpoError::Shape { what, got: data.len(), expected });
            }
            if data.iter().any(|x| !x.is_finite()) {
                return Err(PpoError::NonFinite(what));
            }
        }
        Ok(n)
    }
}

/// Loss terms of one minibatch (before the optimiser step).
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize)]
pub struct LossTerms {
    pub policy_loss: f64,
    pub value_loss: f64,
    pub entropy: f64,
    pub loss: f64,
    pub approx_kl: f64,
    pub clip_frac: f64,
}

/// Statistics of one [`PpoLearner::update`]: loss terms are means over the minibatches run,
/// `grad_norm` the mean pre-clip global norm, `explained_variance` is CleanRL's
/// `1 − Var(R − V_old)/Var(R)` over the whole batch (NaN when Var(R) = 0, as CleanRL).
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize)]
pub struct PpoStats {
    pub policy_loss: f64,
    pub value_loss: f64,
    pub entropy: f64,
    pub approx_kl: f64,
    pub clip_frac: f64,
    pub explained_variance: f64,
    pub grad_norm: f64,
    pub epochs: usize,
    pub minibatches: usize,
}

/// Buffers reused across minibatches (no allocation per minibatch once sized).
#[derive(Clone, Debug, Default)]
pub struct PpoWork {
    pw: MlpWork,
    vw: MlpWork,
    adv: Vec<f32>,
    dmu: Vec<f32>,
    dv: Vec<f32>,
    gather: [Vec<f32>; 6],
}

/// L and ∂L/∂θ for one minibatch; OVERWRITES `grads`. Public so tests and benchmarks can check
/// the loss independently of the optimiser.
pub fn loss_and_grad(
    ac: &ActorCritic,
    mb: &PpoBatch<'_>,
    cfg: &PpoConfig,
    work: &mut PpoWork,
    grads: &mut AcGrads,
) -> Result<LossTerms, PpoError> {
    let n = mb.validate(ac.obs_dim(), ac.act_dim())?;
    normalized_advantages(mb.advantages, cfg.norm_adv, &mut work.adv);
    let (pg, kl, clipped) = policy_loss_and_grad(ac, mb, cfg, work, grads, n)?;
    let entropy = dist::entropy(&ac.log_std) as f64;
    grads.log_std.iter_mut().for_each(|g| *g -= cfg.ent_coef);
    ac.policy.backward(mb.obs, &work.dmu, &mut work.pw, &mut grads.policy, None)?;
    let vl = value_loss_and_grad(&ac.value, mb.obs, mb.returns, mb.old_values, cfg, &mut work.vw, &mut work.dv)?;
    ac.value.backward(mb.obs, &work.dv, &mut work.vw, &mut grads.value, None)?;

    let policy_loss = pg / n as f64;
    let value_loss = 0.5 * vl / n as f64;
    Ok(LossTerms {
        policy_loss,
        value_loss,
        entropy,
        loss: policy_loss - cfg.ent_coef as f64 * entropy + cfg.vf_coef as f64 * value_loss,
        approx_kl: kl / n as f64,
        clip_frac: clipped as f64 / n as f64,
    })
}

/// Â: per-minibatch normalisation (torch's unbiased std; a single sample is left as is).
fn normalized_advantages(advantages: &[f32], norm_adv: bool, out: &mut Vec<f32>) {
    let n = advantages.len();
    out.clear();
    out.extend_from_slice(advantages);
    if norm_adv && n >= 2 {
        let mean = advantages.iter().map(|&x| x as f64).sum::<f64>() / n as f64;
        let var = advantages.iter().map(|&x| (x as f64 - mean).powi(2)).sum::<f64>() / (n - 1) as f64;
        let inv = 1.0 / (var.sqrt() + 1e-8);
        out.iter_mut().for_each(|x| *x = ((*x as f64 - mean) * inv) as f32);
    }
}

/// Bound on |log r| in the surrogate: r = e^20 ≈ 5e8 is far outside any clip range, so only
/// samples no honest behaviour policy makes reach it, and e^20 keeps r, r·Â and the approx-KL
/// term finite in f32.
pub const LOG_RATIO_MAX: f32 = 20.0;

/// The clipped (and dual-clipped) surrogate: Σℓ_i, Σ approx-KL terms and the clipped count;
/// ∂L_pg/∂μ into `work.dmu`, ∂L_pg/∂log σ into `grads.log_std` (overwritten).
fn policy_loss_and_grad(
    ac: &ActorCritic,
    mb: &PpoBatch<'_>,
    cfg: &PpoConfig,
    work: &mut PpoWork,
    grads: &mut AcGrads,
    n: usize,
) -> Result<(f64, f64, usize), PpoError> {
    let (a, eps) = (ac.act_dim(), cfg.clip_coef);
    let mu = ac.policy.forward(mb.obs, n, &mut work.pw)?;
    work.dmu.resize(n * a, 0.0);
    grads.log_std.fill(0.0);
    let inv_n = 1.0 / n as f32;
    let (mut pg, mut kl, mut clipped) = (0.0f64, 0.0f64, 0usize);
    for i in 0..n {
        let (act, m) = (&mb.actions[i * a..(i + 1) * a], &mu[i * a..(i + 1) * a]);
        let raw = dist::log_prob(act, m, &ac.log_std) - mb.behavior_logp[i];
        // Clamped, so a behaviour log-prob of −1e30 (or ±∞ from an action far off π) gives a
        // finite r and approx-KL term; beyond the clamp the sample carries no gradient
        // (docs/design.md §2 "Bad numbers").
        let logratio = raw.clamp(-LOG_RATIO_MAX, LOG_RATIO_MAX);
        let ratio = logratio.exp();
        kl += ((ratio - 1.0) - logratio) as f64;
        clipped += ((ratio - 1.0).abs() > eps) as usize;
        let adv = work.adv[i];
        let l1 = -adv * ratio;
        let l2 = -adv * ratio.clamp(1.0 - eps, 1.0 + eps);
        // d ℓ / d r: the unclipped branch carries −Â; the clipped branch is flat in r whenever
        // it is strictly the larger one.
        let (mut li, mut dl_dr) = if l1 >= l2 { (l1, -adv) } else { (l2, 0.0) };
        if let Some(c) = cfg.dual_clip {
            if adv < 0.0 && li > -c * adv {
                li = -c * adv;
                dl_dr = 0.0;
            }
        }
        pg += li as f64;
        // d r / d logπ = r inside the clamp, 0 beyond it.
        let g = if logratio == raw { dl_dr * ratio * inv_n } else { 0.0 };
        dist::log_prob_backward(act, m, &ac.log_std, g, &mut work.dmu[i * a..(i + 1) * a], &mut grads.log_std);
    }
    Ok((pg, kl, clipped))
}

/// Σ of the (clipped) squared value errors of `value` on `obs (n, ·)`; vf_coef · ½ · ∂/∂V / n
/// into `dv`. Shared with the second value head of PPO + RND (`method/critic.rs`).
pub(crate) fn value_loss_and_grad(
    value: &Mlp,
    obs: &[f32],
    returns: &[f32],
    old_values: &[f32],
    cfg: &PpoConfig,
    vw: &mut MlpWork,
    dv: &mut Vec<f32>,
) -> Result<f64, PpoError> {
    let (eps, n) = (cfg.clip_coef, returns.len());
    let v = value.forward(obs, n, vw)?;
    dv.resize(n, 0.0);
    let mut vl = 0.0f64;
    let scale = cfg.vf_coef * 0.5 * (1.0 / n as f32);
    for (((&vi, &ret), &old), dv) in v.iter().zip(returns).zip(old_values).zip(dv.iter_mut()) {
        let unclipped = (vi - ret) * (vi - ret);
        let (li, dli) = if cfg.clip_vloss {
            let dvo = vi - old;
            let vc = old + dvo.clamp(-eps, eps);
            let clipped_l = (vc - ret) * (vc - ret);
            if unclipped >= clipped_l {
                (unclipped, 2.0 * (vi - ret))
            } else {
                let inside = (-eps..=eps).contains(&dvo) as u8 as f32;
                (clipped_l, 2.0 * (vc - ret) * inside)
            }
        } else {
            (unclipped, 2.0 * (vi - ret))
        };
        vl += li as f64;
        *dv = scale * dli;
    }
    Ok(vl)
}

/// The PPO learner for one policy: model, optimiser, minibatch order and reusable buffers.
#[derive(Clone, Debug)]
pub struct PpoLearner {
    pub ac: ActorCritic,
    pub cfg: PpoConfig,
    /// Adam over three groups: policy MLP, log σ, value MLP.
    opt: Optimizer,
    minibatches: Minibatches,
    grads: AcGrads,
    work: PpoWork,
}

impl PpoLearner {
    /// A fresh model (CleanRL init, seeded) and optimiser.
    pub fn new(obs_dim: usize, act_dim: usize, cfg: PpoConfig, seed: u64) -> Result<Self, PpoError> {
        let mut ac = ActorCritic::new(obs_dim, act_dim, &cfg.hidden, seed)?;
        ac.log_std.fill(cfg.init_log_std);
        Ok(Self::from_model(ac, cfg, seed))
    }

    /// Wrap an existing model; `seed` drives the minibatch shuffle.
    pub fn from_model(ac: ActorCritic, cfg: PpoConfig, seed: u64) -> Self {
        let adam = AdamConfig { lr: cfg.learning_rate, eps: cfg.adam_eps, ..AdamConfig::default() };
        let opt = Optimizer::new(adam, &[ac.policy.num_params(), ac.log_std.len(), ac.value.num_params()]);
        let minibatches = Minibatches::new(ChaCha8Rng::seed_from_u64(seed ^ 0x5050_4f5f_5348_5546));
        PpoLearner { grads: ac.zero_grads(), ac, cfg, opt, minibatches, work: PpoWork::default() }
    }

    /// The minibatch-shuffle RNG. It is not part of the safetensors bytes: a checkpoint keeps
    /// it in its JSON state (`get_seed`, `get_stream`, `get_word_pos` restore it exactly).
    pub fn shuffle_rng(&self) -> &ChaCha8Rng {
        self.minibatches.rng()
    }

    /// Restore the minibatch-shuffle RNG (checkpoint resume).
    pub fn set_shuffle_rng(&mut self, rng: ChaCha8Rng) {
        self.minibatches.set_rng(rng);
    }

    /// Learning rate for the next steps (the runner computes the annealing fraction).
    pub fn set_lr(&mut self, lr: f32) {
        self.opt.adam.set_lr(lr);
    }

    /// V(s) for a batch of normalised observations, using the learner's own buffers.
    pub fn values(&mut self, obs: &[f32], n: usize) -> Result<Vec<f32>, PpoError> {
        Ok(self.ac.values(obs, n, &mut self.work.vw)?.to_vec())
    }

    /// One optimiser step on one minibatch: loss and gradients, global-norm clip, Adam.
    /// Returns the loss terms and the pre-clip gradient norm.
    pub fn minibatch_step(&mut self, mb: &PpoBatch<'_>) -> Result<(LossTerms, f32), PpoError> {
        step(&mut self.ac, &self.cfg, &mut self.opt, &mut self.work, &mut self.grads, mb)
    }

    /// One step of this learner's Adam, with its gradient clip, on a loss other than PPO's (the
    /// self-imitation term, `method/sil.rs`): `loss_and_grad` OVERWRITES the gradients.
    pub fn step_on<T>(
        &mut self,
        loss_and_grad: impl FnOnce(&ActorCritic, &mut AcGrads) -> Result<T, PpoError>,
    ) -> Result<(T, f32), PpoError> {
        let terms = loss_and_grad(&self.ac, &mut self.grads)?;
        let (ac, g) = (&mut self.ac, &mut self.grads);
        let norm = self.opt.step(
            &mut [ac.policy.params_mut(), &mut ac.log_std, ac.value.params_mut()],
            &mut [&mut g.policy, &mut g.log_std, &mut g.value],
            self.cfg.max_grad_norm,
        );
        Ok((terms, norm))
    }

    /// The optimiser steps refused for non-finite gradients.
    pub fn skipped(&self) -> nn::Skipped {
        self.opt.skipped()
    }

    /// A full PPO update: `update_epochs` passes over a seeded shuffle of the batch in
    /// `num_minibatches` minibatches (the last one may be smaller), early stop on `target_kl`.
    pub fn update(&mut self, batch: &PpoBatch<'_>) -> Result<PpoStats, PpoError> {
        let (od, ad) = (self.ac.obs_dim(), self.ac.act_dim());
        let n = batch.validate(od, ad)?;
        let mb_size = (n / self.cfg.num_minibatches.max(1)).max(1);
        let mut gather = std::mem::take(&mut self.work.gather);
        let mut stats = PpoStats::default();
        let (ac, cfg, opt, work, grads) = (&mut self.ac, &self.cfg, &mut self.opt, &mut self.work, &mut self.grads);
        let result = self.minibatches.run(n, cfg.update_epochs, mb_size, |rows, _| -> Result<Flow, PpoError> {
            let sources: [(&[f32], usize); 6] = [
                (batch.obs, od),
                (batch.actions, ad),
                (batch.behavior_logp, 1),
                (batch.advantages, 1),
                (batch.returns, 1),
                (batch.old_values, 1),
            ];
            nn::gather(&mut gather, sources, rows);
            let [obs, actions, behavior_logp, advantages, returns, old_values] = &gather;
            let mb = PpoBatch { obs, actions, behavior_logp, advantages, returns, old_values };
            let (t, norm) = step(ac, cfg, opt, work, grads, &mb)?;
            stats.add(&t, norm);
            Ok(if matches!(cfg.target_kl, Some(k) if t.approx_kl > k as f64) {
                Flow::StopAfterEpoch
            } else {
                Flow::Continue
            })
        });
        self.work.gather = gather;
        stats.epochs = result?;
        stats.finish(batch);
        Ok(stats)
    }

    /// Parameters plus Adam state (`adam.m.<name>`, `adam.v.<name>`, metadata `adam_t`, `lr`).
    pub fn to_safetensors(&self) -> Result<Vec<u8>, TensorIoError> {
        let ac = &self.ac;
        let mut t = ac.named(ac.policy.params(), &ac.log_std, ac.value.params());
        t.extend(self.opt.moment_tensors(|g| ac.named(g[0], g[1], g[2])));
        let mut meta = ac.arch_metadata();
        meta.extend(self.opt.metadata());
        meta.insert("lr".into(), self.opt.adam.cfg.lr.to_string());
        save_tensors(&t, meta)
    }

    /// Restore parameters and Adam state saved by [`PpoLearner::to_safetensors`] into a learner
    /// of the same architecture. On error nothing is changed.
    pub fn load_safetensors(&mut self, bytes: &[u8]) -> Result<(), PpoError> {
        let (mut map, meta) = load_tensors(bytes)?;
        let mut ac = self.ac.clone();
        ac.load_tensor_map(&mut map)?;
        let opt = self.opt.read(&meta, |pre| {
            let mut sub: io::TensorMap =
                map.iter().filter_map(|(k, v)| Some((k.strip_prefix(pre)?.to_string(), v.clone()))).collect();
            let mut tmp = ac.clone();
            tmp.load_tensor_map(&mut sub)?;
            Ok(vec![tmp.policy.params().to_vec(), tmp.log_std.clone(), tmp.value.params().to_vec()])
        })?;
        self.ac = ac;
        self.opt = opt;
        Ok(())
    }
}

/// Loss and gradients of one minibatch, then the clipped Adam step on the actor-critic's three groups.
fn step(
    ac: &mut ActorCritic,
    cfg: &PpoConfig,
    opt: &mut Optimizer,
    work: &mut PpoWork,
    grads: &mut AcGrads,
    mb: &PpoBatch<'_>,
) -> Result<(LossTerms, f32), PpoError> {
    let terms = loss_and_grad(ac, mb, cfg, work, grads)?;
    let norm = opt.step(
        &mut [ac.policy.params_mut(), &mut ac.log_std, ac.value.params_mut()],
        &mut [&mut grads.policy, &mut grads.log_std, &mut grads.value],
        cfg.max_grad_norm,
    );
    Ok((terms, norm))
}

impl PpoStats {
    fn add(&mut self, t: &LossTerms, grad_norm: f32) {
        self.policy_loss += t.policy_loss;
        self.value_loss += t.value_loss;
        self.entropy += t.entropy;
        self.approx_kl += t.approx_kl;
        self.clip_frac += t.clip_frac;
        self.grad_norm += grad_norm as f64;
        self.minibatches += 1;
    }

    /// Means over the minibatches, and the batch's explained variance.
    fn finish(&mut self, batch: &PpoBatch<'_>) {
        let m = self.minibatches.max(1) as f64;
        for s in [
            &mut self.policy_loss,
            &mut self.value_loss,
            &mut self.entropy,
            &mut self.approx_kl,
            &mut self.clip_frac,
            &mut self.grad_norm,
        ] {
            *s /= m;
        }
        self.explained_variance = explained_variance(batch.old_values, batch.returns);
    }
}

/// CleanRL's explained variance `1 − Var(y − ŷ)/Var(y)` (population variances; NaN if Var(y) = 0).
pub fn explained_variance(pred: &[f32], target: &[f32]) -> f64 {
    fn var(xs: impl Iterator<Item = f64> + Clone) -> f64 {
        let n = xs.clone().count() as f64;
        let m = xs.clone().sum::<f64>() / n;
        xs.map(|x| (x - m).powi(2)).sum::<f64>() / n
    }
    if pred.len() != target.len() || target.is_empty() {
        return f64::NAN;
    }
    let vy = var(target.iter().map(|&t| t as f64));
    if vy == 0.0 {
        return f64::NAN;
    }
    1.0 - var(target.iter().zip(pred).map(|(&t, &p)| t as f64 - p as f64)) / vy
}

#[cfg(test)]
mod tests;
