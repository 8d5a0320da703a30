//! GAIL discriminator (Ho & Ermon 2016; the paper's Eq. 3), the source of the imitation term in
//! πi's reward for M3 (docs/design.md §2 "GAIL").
//!
//! For a state-action pair (s, a), s normalised with the policies' observation normaliser and
//! a the action the env executed (clipped to its bounds, mapped to [−1, 1]):
//! ```text
//! z      = D_net([s, a])                          tanh MLP, one logit
//! D(s,a) = sigmoid(z)                             probability that (s, a) is the expert's
//! L_D    = mean_agent softplus(z) + mean_expert softplus(−z)
//!        = −mean_agent log(1 − D) − mean_expert log D      (binary cross-entropy, expert = 1)
//! r_gail = −log(1 − D(s, a)) = softplus(z)       (`reward = "positive"`, the `imitation`
//!                                                 library's GAIL reward; the default)
//! r_gail = log D − log(1 − D) = z                  (`reward = "logit"`, AIRL's form)
//! ```
//! Each minibatch pairs m fresh agent pairs (a shuffle of the batch) with m expert pairs drawn
//! uniformly from the demonstrations, so both classes weigh alike however many demos there are.
//! The two forms bias episode length in opposite directions where episodes can end early.
//! −log(1 − D) is positive at every step, so more steps always pay: a policy is never pushed to
//! end episodes early (log D's bias), but where success ends the episode — the roundabouts —
//! waiting out the time limit can earn more than finishing (with the truncation bootstrap a car
//! stopped at the entry is worth r/(1 − γ)). The logit is negative wherever the agent is unlike
//! the expert, so standing still costs, but where the discriminator wins everywhere ending the
//! episode pays (docs/design.md §2 has what each did on the roundabouts).

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::Serialize;

use crate::config::{GailConfig, RewardForm};
use crate::nn::{
    load_tensors, save_tensors, Activation, AdamConfig, Flow, Minibatches, Mlp, MlpError, MlpWork, Optimizer,
    TensorIoError,
};

#[derive(Debug, thiserror::Error)]
pub enum GailError {
    #[error("GAIL batch field {what}: length {got}, expected {expected}")]
    Shape { what: &'static str, got: usize, expected: usize },
    #[error("GAIL batch field {0} holds a non-finite value")]
    NonFinite(&'static str),
    #[error("GAIL needs at least one expert pair")]
    NoExpert,
    #[error(transparent)]
    Mlp(#[from] MlpError),
    #[error(transparent)]
    Io(#[from] TensorIoError),
}

/// n state-action pairs, row-major: `obs (n, D)` normalised, `actions (n, A)` in [−1, 1].
#[derive(Clone, Copy, Debug)]
pub struct Pairs<'a> {
    pub obs: &'a [f32],
    pub actions: &'a [f32],
}

impl Pairs<'_> {
    fn validate(&self, d: usize, a: usize) -> Result<usize, GailError> {
        let n = self.actions.len() / a.max(1);
        for (what, x, want) in [("obs", self.obs, n * d), ("actions", self.actions, n * a)] {
            if x.len() != want {
                return Err(GailError::Shape { what, got: x.len(), expected: want });
            }
            if x.iter().any(|v| !v.is_finite()) {
                return Err(GailError::NonFinite(what));
            }
        }
        Ok(n)
    }
}

/// log(1 + eˣ) without overflow.
pub fn softplus(x: f32) -> f32 {
    x.max(0.0) + (-x.abs()).exp().ln_1p()
}

pub fn sigmoid(x: f32) -> f32 {
    if x >= 0.0 {
        1.0 / (1.0 + (-x).exp())
    } else {
        let e = x.exp();
        e / (1.0 + e)
    }
}

/// Figures of one minibatch, or means over a [`Gail::train`].
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize)]
pub struct GailStats {
    pub loss: f64,
    /// Share of expert pairs with D > ½ and of agent pairs with D < ½.
    pub expert_accuracy: f64,
    pub agent_accuracy: f64,
    /// Mean D on each class.
    pub expert_d: f64,
    pub agent_d: f64,
    pub grad_norm: f64,
    pub minibatches: usize,
}

/// The discriminator network: `[s, a] → logit`.
#[derive(Clone, Debug, PartialEq)]
pub struct Discriminator {
    pub net: Mlp,
    obs_dim: usize,
}

#[derive(Clone, Debug, Default)]
pub struct DiscWork {
    mlp: MlpWork,
    input: Vec<f32>,
    dlogit: Vec<f32>,
}

impl Discriminator {
    pub fn new(obs_dim: usize, act_dim: usize, hidden: &[usize], seed: u64) -> Result<Discriminator, MlpError> {
        let sizes = [&[obs_dim + act_dim][..], hidden, &[1]].concat();
        let mut net = Mlp::new(&sizes, Activation::Tanh, Activation::Identity)?;
        net.init_orthogonal(2f32.sqrt(), 1.0, &mut ChaCha8Rng::seed_from_u64(seed));
        Ok(Discriminator { net, obs_dim })
    }

    pub fn act_dim(&self) -> usize {
        self.net.in_dim() - self.obs_dim
    }

    /// Logits of `parts` stacked in order (their rows concatenated); the input stays in `work`.
    fn logits<'w>(&self, parts: &[Pairs<'_>], work: &'w mut DiscWork) -> Result<&'w [f32], GailError> {
        let (d, a) = (self.obs_dim, self.act_dim());
        work.input.clear();
        let mut n = 0;
        for p in parts {
            let m = p.validate(d, a)?;
            for i in 0..m {
                work.input.extend_from_slice(&p.obs[i * d..(i + 1) * d]);
                work.input.extend_from_slice(&p.actions[i * a..(i + 1) * a]);
            }
            n += m;
        }
        Ok(self.net.forward(&work.input, n, &mut work.mlp)?)
    }

    /// r_gail per pair in the given form.
    pub fn rewards(&self, pairs: &Pairs<'_>, form: RewardForm, work: &mut DiscWork) -> Result<Vec<f32>, GailError> {
        let z = self.logits(&[*pairs], work)?;
        Ok(match form {
            RewardForm::Positive => z.iter().map(|&z| softplus(z)).collect(),
            RewardForm::Logit => z.to_vec(),
        })
    }

    /// D(s, a) per pair.
    pub fn probabilities(&self, pairs: &Pairs<'_>, work: &mut DiscWork) -> Result<Vec<f32>, GailError> {
        Ok(self.logits(&[*pairs], work)?.iter().map(|&z| sigmoid(z)).collect())
    }
}

/// L_D and ∂L_D/∂θ of one minibatch; OVERWRITES `grads`.
pub fn loss_and_grad(
    disc: &Discriminator,
    agent: &Pairs<'_>,
    expert: &Pairs<'_>,
    work: &mut DiscWork,
    grads: &mut [f32],
) -> Result<GailStats, GailError> {
    let (d, a) = (disc.obs_dim, disc.act_dim());
    let (na, ne) = (agent.validate(d, a)?, expert.validate(d, a)?);
    if ne == 0 {
        return Err(GailError::NoExpert);
    }
    let z = disc.logits(&[*agent, *expert], work)?.to_vec();
    work.dlogit.clear();
    let mut s = GailStats { minibatches: 1, ..GailStats::default() };
    let (mut la, mut le) = (0f64, 0f64);
    for &zi in &z[..na] {
        la += softplus(zi) as f64;
        let p = sigmoid(zi);
        s.agent_d += p as f64;
        s.agent_accuracy += (p < 0.5) as u8 as f64;
        work.dlogit.push(p / na.max(1) as f32);
    }
    for &zi in &z[na..] {
        le += softplus(-zi) as f64;
        let p = sigmoid(zi);
        s.expert_d += p as f64;
        s.expert_accuracy += (p > 0.5) as u8 as f64;
        work.dlogit.push(-sigmoid(-zi) / ne as f32);
    }
    let (naf, nef) = (na.max(1) as f64, ne as f64);
    s.loss = la / naf + le / nef;
    s.agent_d /= naf;
    s.agent_accuracy /= naf;
    s.expert_d /= nef;
    s.expert_accuracy /= nef;
    let DiscWork { mlp, input, dlogit } = work;
    disc.net.backward(input, dlogit, mlp, grads, None)?;
    Ok(s)
}

/// Normalises raw expert observations `(rows, D)` into `out` as the policies' inputs.
pub type Normalize<'a> = dyn Fn(&[f32], &mut [f32]) -> anyhow::Result<()> + 'a;

/// The discriminator with its optimiser, sampling RNG and buffers.
#[derive(Clone, Debug)]
pub struct Gail {
    pub disc: Discriminator,
    pub cfg: GailConfig,
    /// Adam over the discriminator's one group.
    opt: Optimizer,
    /// Shuffles the agent pairs and draws the expert pairs.
    minibatches: Minibatches,
    grads: Vec<f32>,
    work: DiscWork,
    gather: [Vec<f32>; 4],
}

impl Gail {
    pub fn new(obs_dim: usize, act_dim: usize, cfg: GailConfig, seed: u64) -> Result<Gail, GailError> {
        let disc = Discriminator::new(obs_dim, act_dim, &cfg.hidden, seed)?;
        let p = disc.net.num_params();
        Ok(Gail {
            opt: Optimizer::new(AdamConfig { lr: cfg.learning_rate, ..AdamConfig::default() }, &[p]),
            grads: vec![0.0; p],
            minibatches: Minibatches::new(ChaCha8Rng::seed_from_u64(seed ^ 0x4741_494c_5f53_4d50)),
            work: DiscWork::default(),
            gather: Default::default(),
            disc,
            cfg,
        })
    }

    pub fn rng(&self) -> &ChaCha8Rng {
        self.minibatches.rng()
    }

    pub fn set_rng(&mut self, rng: ChaCha8Rng) {
        self.minibatches.set_rng(rng);
    }

    /// `epochs` passes over a shuffle of `agent`, each minibatch beside as many pairs drawn
    /// uniformly from `expert`. `normalize` turns raw expert observations into the policies'
    /// input (it is applied only to the drawn rows).
    pub fn train(
        &mut self,
        agent: &Pairs<'_>,
        expert_obs_raw: &[f32],
        expert_actions: &[f32],
        normalize: &Normalize<'_>,
    ) -> anyhow::Result<GailStats> {
        let (d, a) = (self.disc.obs_dim, self.disc.act_dim());
        let n = agent.validate(d, a)?;
        let ne = expert_actions.len() / a;
        if ne == 0 {
            return Err(GailError::NoExpert.into());
        }
        let [ga_obs, ga_act, ge_raw, ge_act] = &mut self.gather;
        let mut ge_obs = Vec::new();
        let mut total = GailStats::default();
        let (disc, opt, grads, work, max_norm) =
            (&mut self.disc, &mut self.opt, &mut self.grads, &mut self.work, self.cfg.max_grad_norm);
        self.minibatches.run(n, self.cfg.epochs, self.cfg.minibatch_size, |rows, rng| -> anyhow::Result<Flow> {
            for buf in [&mut *ga_obs, &mut *ga_act, &mut *ge_raw, &mut *ge_act] {
                buf.clear();
            }
            for &i in rows {
                ga_obs.extend_from_slice(&agent.obs[i * d..(i + 1) * d]);
                ga_act.extend_from_slice(&agent.actions[i * a..(i + 1) * a]);
                let j = rng.random_range(0..ne);
                ge_raw.extend_from_slice(&expert_obs_raw[j * d..(j + 1) * d]);
                ge_act.extend_from_slice(&expert_actions[j * a..(j + 1) * a]);
            }
            ge_obs.resize(ge_raw.len(), 0.0);
            normalize(ge_raw, &mut ge_obs)?;
            let agent = Pairs { obs: ga_obs, actions: ga_act };
            let s = loss_and_grad(disc, &agent, &Pairs { obs: &ge_obs, actions: ge_act }, work, grads)?;
            let norm = opt.step(&mut [disc.net.params_mut()], &mut [&mut grads[..]], max_norm);
            total.add(&s, norm);
            Ok(Flow::Continue)
        })?;
        total.finish();
        Ok(total)
    }

    /// The optimiser steps refused for non-finite gradients.
    pub fn skipped(&self) -> crate::nn::Skipped {
        self.opt.skipped()
    }

    pub fn rewards(&mut self, pairs: &Pairs<'_>) -> Result<Vec<f32>, GailError> {
        self.disc.rewards(pairs, self.cfg.reward, &mut self.work)
    }

    /// Parameters and Adam state (`adam.m.<name>`, `adam.v.<name>`, metadata `adam_t`).
    pub fn to_safetensors(&self) -> Result<Vec<u8>, TensorIoError> {
        let net = &self.disc.net;
        let mut t = net.named("disc", net.params());
        t.extend(self.opt.moment_tensors(|g| net.named("disc", g[0])));
        let mut meta = self.opt.metadata();
        meta.insert("obs_dim".to_string(), self.disc.obs_dim.to_string());
        save_tensors(&t, meta)
    }

    /// Restores what [`Gail::to_safetensors`] wrote into a discriminator of the same
    /// architecture; on error nothing is changed.
    pub fn load_safetensors(&mut self, bytes: &[u8]) -> Result<(), GailError> {
        let (mut map, meta) = load_tensors(bytes)?;
        let net = &self.disc.net;
        let mut read = |pre: &str| -> Result<Vec<Vec<f32>>, TensorIoError> {
            let mut flat = vec![0.0; net.num_params()];
            net.load_named(&format!("{pre}disc"), &mut map, &mut flat)?;
            Ok(vec![flat])
        };
        let params = read("")?;
        let opt = self.opt.read(&meta, read)?;
        self.disc.net.params_mut().copy_from_slice(&params[0]);
        self.opt = opt;
        Ok(())
    }
}

impl GailStats {
    fn add(&mut self, s: &GailStats, grad_norm: f32) {
        self.loss += s.loss;
        self.expert_accuracy += s.expert_accuracy;
        self.agent_accuracy += s.agent_accuracy;
        self.expert_d += s.expert_d;
        self.agent_d += s.agent_d;
        self.grad_norm += grad_norm as f64;
        self.minibatches += 1;
    }

    /// Means over the minibatches.
    fn finish(&mut self) {
        let m = self.minibatches.max(1) as f64;
        for x in [
            &mut self.loss,
            &mut self.expert_accuracy,
            &mut self.agent_accuracy,
            &mut self.expert_d,
            &mut self.agent_d,
            &mut self.grad_norm,
        ] {
            *x /= m;
        }
    }
}

#[cfg(test)]
mod tests;
