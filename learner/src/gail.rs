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

use std::collections::HashMap;

use rand::seq::SliceRandom;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use crate::nn::{clip_grad_norm, load_tensors, save_tensors, Activation, Adam, AdamConfig, AdamMoments, Mlp, MlpError, MlpWork, TensorIoError};

/// GAIL hyperparameters (`[gail]` in the config); the reward weight is `reward.gail_weight`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct GailConfig {
    /// The demonstrations (`.npz` from `valex record-expert`); required for M3.
    pub demos: Option<std::path::PathBuf>,
    pub hidden: Vec<usize>,
    pub learning_rate: f32,
    /// Passes over each fresh batch.
    pub epochs: usize,
    /// Agent pairs per minibatch; as many expert pairs join them.
    pub minibatch_size: usize,
    pub max_grad_norm: f32,
    /// Scale the GAIL stream by the running std of its discounted return (clip ±10) before
    /// it is weighted into πi's reward.
    pub normalize_reward: bool,
    pub reward: RewardForm,
}

/// Which function of the discriminator's logit πi is paid (see the module docs).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum RewardForm {
    /// −log(1 − D) = softplus(z) ≥ 0.
    Positive,
    /// log D − log(1 − D) = z.
    Logit,
}

impl Default for GailConfig {
    fn default() -> Self {
        GailConfig {
            demos: None,
            hidden: vec![64, 64],
            learning_rate: 3e-4,
            epochs: 1,
            minibatch_size: 256,
            max_grad_norm: 1.0,
            normalize_reward: true,
            reward: RewardForm::Positive,
        }
    }
}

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

/// The discriminator with its optimiser, sampling RNG and buffers.
#[derive(Clone, Debug)]
pub struct Gail {
    pub disc: Discriminator,
    pub cfg: GailConfig,
    adam: Adam,
    moments: AdamMoments,
    grads: Vec<f32>,
    rng: ChaCha8Rng,
    work: DiscWork,
    gather: [Vec<f32>; 4],
    idx: Vec<usize>,
}

impl Gail {
    pub fn new(obs_dim: usize, act_dim: usize, cfg: GailConfig, seed: u64) -> Result<Gail, GailError> {
        let disc = Discriminator::new(obs_dim, act_dim, &cfg.hidden, seed)?;
        let p = disc.net.num_params();
        Ok(Gail {
            adam: Adam::new(AdamConfig { lr: cfg.learning_rate, ..AdamConfig::default() }),
            moments: AdamMoments::zeros(p),
            grads: vec![0.0; p],
            rng: ChaCha8Rng::seed_from_u64(seed ^ 0x4741_494c_5f53_4d50),
            work: DiscWork::default(),
            gather: Default::default(),
            idx: Vec::new(),
            disc,
            cfg,
        })
    }

    pub fn rng(&self) -> &ChaCha8Rng {
        &self.rng
    }

    pub fn set_rng(&mut self, rng: ChaCha8Rng) {
        self.rng = rng;
    }

    /// `epochs` passes over a shuffle of `agent`, each minibatch beside as many pairs drawn
    /// uniformly from `expert`. `normalize` turns raw expert observations into the policies'
    /// input (it is applied only to the drawn rows).
    pub fn train(
        &mut self,
        agent: &Pairs<'_>,
        expert_obs_raw: &[f32],
        expert_actions: &[f32],
        normalize: &dyn Fn(&[f32], &mut [f32]) -> anyhow::Result<()>,
    ) -> anyhow::Result<GailStats> {
        let (d, a) = (self.disc.obs_dim, self.disc.act_dim());
        let n = agent.validate(d, a)?;
        let ne = expert_actions.len() / a;
        if ne == 0 {
            return Err(GailError::NoExpert.into());
        }
        let mut idx = std::mem::take(&mut self.idx);
        let [ga_obs, ga_act, ge_raw, ge_act] = &mut self.gather;
        let mut ge_obs = Vec::new();
        idx.clear();
        idx.extend(0..n);
        let mut total = GailStats::default();
        for _ in 0..self.cfg.epochs {
            idx.shuffle(&mut self.rng);
            for chunk in idx.chunks(self.cfg.minibatch_size.max(1)) {
                ga_obs.clear();
                ga_act.clear();
                ge_raw.clear();
                ge_act.clear();
                for &i in chunk {
                    ga_obs.extend_from_slice(&agent.obs[i * d..(i + 1) * d]);
                    ga_act.extend_from_slice(&agent.actions[i * a..(i + 1) * a]);
                    let j = self.rng.random_range(0..ne);
                    ge_raw.extend_from_slice(&expert_obs_raw[j * d..(j + 1) * d]);
                    ge_act.extend_from_slice(&expert_actions[j * a..(j + 1) * a]);
                }
                ge_obs.resize(ge_raw.len(), 0.0);
                normalize(ge_raw, &mut ge_obs)?;
                let s = loss_and_grad(
                    &self.disc,
                    &Pairs { obs: ga_obs, actions: ga_act },
                    &Pairs { obs: &ge_obs, actions: ge_act },
                    &mut self.work,
                    &mut self.grads,
                )?;
                let norm = clip_grad_norm(&mut [&mut self.grads], self.cfg.max_grad_norm);
                self.adam.begin_step();
                self.adam.update(self.disc.net.params_mut(), &self.grads, &mut self.moments);
                total.loss += s.loss;
                total.expert_accuracy += s.expert_accuracy;
                total.agent_accuracy += s.agent_accuracy;
                total.expert_d += s.expert_d;
                total.agent_d += s.agent_d;
                total.grad_norm += norm as f64;
                total.minibatches += 1;
            }
        }
        self.idx = idx;
        let m = total.minibatches.max(1) as f64;
        for x in [&mut total.loss, &mut total.expert_accuracy, &mut total.agent_accuracy, &mut total.expert_d, &mut total.agent_d, &mut total.grad_norm] {
            *x /= m;
        }
        Ok(total)
    }

    pub fn rewards(&mut self, pairs: &Pairs<'_>) -> Result<Vec<f32>, GailError> {
        self.disc.rewards(pairs, self.cfg.reward, &mut self.work)
    }

    /// Parameters and Adam state (`adam.m.<name>`, `adam.v.<name>`, metadata `adam_t`).
    pub fn to_safetensors(&self) -> Result<Vec<u8>, TensorIoError> {
        let net = &self.disc.net;
        let mut t = net.named("disc", net.params());
        t.extend(net.named("adam.m.disc", &self.moments.m));
        t.extend(net.named("adam.v.disc", &self.moments.v));
        let meta = HashMap::from([
            ("adam_t".to_string(), self.adam.t.to_string()),
            ("obs_dim".to_string(), self.disc.obs_dim.to_string()),
        ]);
        save_tensors(&t, meta)
    }

    /// Restores what [`Gail::to_safetensors`] wrote into a discriminator of the same
    /// architecture; on error nothing is changed.
    pub fn load_safetensors(&mut self, bytes: &[u8]) -> Result<(), GailError> {
        let (mut map, meta) = load_tensors(bytes)?;
        let net = &self.disc.net;
        let mut flat = [vec![0.0; net.num_params()], vec![0.0; net.num_params()], vec![0.0; net.num_params()]];
        for (name, dst) in ["disc", "adam.m.disc", "adam.v.disc"].iter().zip(flat.iter_mut()) {
            net.load_named(name, &mut map, dst)?;
        }
        let t = meta
            .get("adam_t")
            .ok_or_else(|| TensorIoError::Metadata("adam_t".into(), "missing".into()))?
            .parse()
            .map_err(|e: std::num::ParseIntError| TensorIoError::Metadata("adam_t".into(), e.to_string()))?;
        let [p, m, v] = flat;
        self.disc.net.params_mut().copy_from_slice(&p);
        self.moments.m = m;
        self.moments.v = v;
        self.adam.t = t;
        Ok(())
    }
}

#[cfg(test)]
mod tests;
