//! Self-imitation learning for πi (Oh et al. 2018, "Self-Imitation Learning"; `[sil]`): replay
//! the agent's own past steps whose return beat the value estimate, and imitate them. Aimed at
//! sparse rewards, where a rare success is seen once in one batch and PPO forgets it.
//! ```text
//! R_t   = r_t + γ R_{t+1}, from the episode's termination back (R = r at the terminal step)
//! c_t   = max(R_t − V(s_t), 0)
//! L_sil = w · [ −mean log π(a_t|s_t) · c_t  +  β · ½ mean c_t² ]
//! ```
//! r is the scaled extrinsic stream πi learns from, so R and V share units. Only episodes that
//! terminate inside one chunk enter the buffer: a time limit or an unfinished episode has no
//! Monte-Carlo return, and an episode's steps in an earlier chunk are gone by then.
//!
//! The buffer keeps the last `capacity` such steps (raw s, a as sampled, R). After every PPO
//! update of πi, `updates` minibatches are drawn uniformly from the buffered steps with c > 0
//! under the current V and normalisation (the support of the paper's c-prioritised replay):
//! once V has learnt a step's return, it stops being imitated. Each minibatch is one step of
//! πi's own Adam with its gradient clip. The buffer is not in checkpoints: a resumed run
//! refills it. With `learn_std = false` the imitation's gradient on log σ is dropped: it
//! moves πi's mean toward the imitated actions and leaves σ to PPO.
//!
//! The draws are by rejection: a step drawn uniformly from the whole buffer is kept when its
//! R beats V(s) under the round's starting V, computed once for each distinct step drawn. The kept
//! steps are uniform over the positive ones, as drawing from an explicit list of them would be,
//! but V is evaluated on about `updates · minibatch_size / share of positives` steps instead of
//! on all `capacity` (10⁵) every iteration, which took longer than πi's whole PPO update.

use anyhow::{Context, Result};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::Serialize;

use crate::config::SilConfig;
use crate::method::ppo::{AcGrads, ActorCritic, PpoError, PpoLearner};
use crate::nn::MlpWork;
use crate::rl::batch::Batch;
use crate::rl::dist;
use crate::rl::normalize::ObsNormalizer;

/// What one round of self-imitation did (means over its minibatches).
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize)]
pub struct SilStats {
    /// Steps in the buffer.
    pub buffered: usize,
    /// Distinct steps whose V the draws computed.
    pub evaluated: usize,
    /// Buffered steps with c > 0: exact when every step was evaluated, else the evaluated
    /// steps' share times `buffered` (they were drawn uniformly).
    pub positive: f64,
    pub policy_loss: f64,
    pub value_loss: f64,
    /// Mean c of the imitated steps.
    pub advantage: f64,
    pub grad_norm: f64,
}

/// The replay buffer and its sampling stream.
#[derive(Clone, Debug)]
pub struct Sil {
    cfg: SilConfig,
    obs_dim: usize,
    act_dim: usize,
    obs: Vec<f32>,
    actions: Vec<f32>,
    returns: Vec<f32>,
    /// Next slot to overwrite once full.
    next: usize,
    rng: ChaCha8Rng,
}

impl Sil {
    pub fn new(cfg: &SilConfig, obs_dim: usize, act_dim: usize, seed: u64) -> Sil {
        Sil {
            cfg: cfg.clone(),
            obs_dim,
            act_dim,
            obs: Vec::new(),
            actions: Vec::new(),
            returns: Vec::new(),
            next: 0,
            rng: ChaCha8Rng::seed_from_u64(seed),
        }
    }

    /// `[improving]` turns self-imitation off and on by its weight; the buffer stays.
    pub fn set_weight(&mut self, weight: f32) {
        self.cfg.weight = weight;
    }

    pub fn active(&self) -> bool {
        self.cfg.enabled()
    }

    pub fn len(&self) -> usize {
        self.returns.len()
    }

    pub fn is_empty(&self) -> bool {
        self.returns.is_empty()
    }

    /// Buffers the steps of every episode that terminated within a chunk of `batch`, with R from
    /// `rewards` (one per row). Returns how many steps entered.
    pub fn add(&mut self, batch: &Batch, rewards: &[f32], gamma: f32) -> usize {
        let (d, a) = (self.obs_dim, self.act_dim);
        let mut added = 0;
        for (row, ret) in terminated_returns(batch, rewards, gamma) {
            let (o, x) = (&batch.obs[row * d..(row + 1) * d], &batch.actions[row * a..(row + 1) * a]);
            if self.returns.len() < self.cfg.capacity {
                self.obs.extend_from_slice(o);
                self.actions.extend_from_slice(x);
                self.returns.push(ret);
            } else {
                let i = self.next;
                self.obs[i * d..(i + 1) * d].copy_from_slice(o);
                self.actions[i * a..(i + 1) * a].copy_from_slice(x);
                self.returns[i] = ret;
                self.next = (i + 1) % self.cfg.capacity;
            }
            added += 1;
        }
        added
    }

    /// `updates` self-imitation steps on `learner` (πi) from the buffer, observations normalised
    /// with `norm` (the statistics πi's PPO update just used).
    pub fn train(&mut self, learner: &mut PpoLearner, norm: &ObsNormalizer) -> Result<SilStats> {
        let (d, a, n) = (self.obs_dim, self.act_dim, self.len());
        let mut stats = SilStats { buffered: n, ..SilStats::default() };
        if n == 0 {
            return Ok(stats);
        }
        let m = self.cfg.minibatch_size;
        let draw = self.draw_positive(learner, norm, self.cfg.updates * m)?;
        stats.evaluated = draw.evaluated;
        stats.positive = draw.positive_share * n as f64;
        if draw.picks.is_empty() {
            return Ok(stats);
        }
        let (mut raw, mut mb_obs) = (vec![0f32; m * d], vec![0f32; m * d]);
        let (mut mb_act, mut mb_ret) = (vec![0f32; m * a], vec![0f32; m]);
        let mut work = SilWork::default();
        for picks in draw.picks.chunks_exact(m) {
            for (j, &i) in picks.iter().enumerate() {
                raw[j * d..(j + 1) * d].copy_from_slice(&self.obs[i * d..(i + 1) * d]);
                mb_act[j * a..(j + 1) * a].copy_from_slice(&self.actions[i * a..(i + 1) * a]);
                mb_ret[j] = self.returns[i];
            }
            norm.normalize(&raw, &mut mb_obs).context("self-imitation: normalising a minibatch")?;
            let mb = SilBatch { obs: &mb_obs, actions: &mb_act, returns: &mb_ret };
            let (w, beta, learn_std) = (self.cfg.weight, self.cfg.value_coef, self.cfg.learn_std);
            let (t, norm) = learner.step_on(|ac, grads| {
                let t = loss_and_grad(ac, &mb, w, beta, &mut work, grads)?;
                if !learn_std {
                    grads.log_std.fill(0.0); // Adam's momentum from PPO's steps still moves it
                }
                Ok(t)
            })?;
            stats.policy_loss += t.policy_loss;
            stats.value_loss += t.value_loss;
            stats.advantage += t.advantage;
            stats.grad_norm += norm as f64;
        }
        let u = self.cfg.updates as f64;
        stats.policy_loss /= u;
        stats.value_loss /= u;
        stats.advantage /= u;
        stats.grad_norm /= u;
        Ok(stats)
    }

    /// `need` buffer indices drawn uniformly, with replacement, from the steps whose R beats V(s)
    /// under `learner`'s current V; none when no step does. Rejection sampling: candidates are
    /// drawn from the whole buffer in chunks sized by the acceptance so far, V is computed once
    /// per distinct candidate, and once every step has been evaluated the rest are drawn straight
    /// from the positive ones (the same distribution, and an end when there are none).
    fn draw_positive(&mut self, learner: &mut PpoLearner, norm: &ObsNormalizer, need: usize) -> Result<Draw> {
        let (d, n) = (self.obs_dim, self.len());
        // V(s_i), once `known`.
        let (mut value, mut known) = (vec![0f32; n], vec![false; n]);
        let (mut evaluated, mut drawn, mut accepted) = (0usize, 0usize, 0usize);
        let mut picks = Vec::with_capacity(need);
        let (mut cand, mut fresh, mut raw, mut obs) = (Vec::new(), Vec::new(), Vec::new(), Vec::new());
        while picks.len() < need && evaluated < n {
            // Expected draws to fill what is missing at the acceptance seen so far.
            let share = (accepted + 1) as f64 / (drawn + 1) as f64;
            let size = (((need - picks.len()) as f64 / share).ceil() as usize).clamp(256, 4 * n.max(64));
            cand.clear();
            cand.extend((0..size).map(|_| self.rng.random_range(0..n)));
            fresh.clear();
            for &i in &cand {
                if !known[i] {
                    known[i] = true;
                    fresh.push(i);
                }
            }
            if !fresh.is_empty() {
                raw.clear();
                fresh.iter().for_each(|&i| raw.extend_from_slice(&self.obs[i * d..(i + 1) * d]));
                obs.resize(raw.len(), 0.0);
                norm.normalize(&raw, &mut obs).context("self-imitation: normalising the drawn steps")?;
                let v = learner.values(&obs, fresh.len())?;
                fresh.iter().zip(&v).for_each(|(&i, &v)| value[i] = v);
                evaluated += fresh.len();
            }
            for &i in &cand {
                drawn += 1;
                if self.returns[i] > value[i] {
                    accepted += 1;
                    if picks.len() < need {
                        picks.push(i);
                    }
                }
            }
        }
        let positive: Vec<usize> = (0..n).filter(|&i| known[i] && self.returns[i] > value[i]).collect();
        let positive_share = positive.len() as f64 / evaluated as f64;
        if picks.len() < need {
            // Every step evaluated (the loop's other exit).
            if positive.is_empty() {
                picks.clear();
            } else {
                picks.extend((picks.len()..need).map(|_| positive[self.rng.random_range(0..positive.len())]));
            }
        }
        Ok(Draw { picks, evaluated, positive_share })
    }
}

/// What [`Sil::draw_positive`] drew.
struct Draw {
    picks: Vec<usize>,
    evaluated: usize,
    positive_share: f64,
}

/// `(row, R)` for every step of an episode that terminated inside its chunk, in row order (so
/// the buffer's FIFO drops the earliest steps first); R runs back from each termination.
pub fn terminated_returns(batch: &Batch, rewards: &[f32], gamma: f32) -> Vec<(usize, f32)> {
    let mut out = Vec::new();
    for s in &batch.segments {
        for j in 0..s.k {
            let mut ret: Option<f32> = None;
            for t in (0..s.t).rev() {
                let row = s.start + t * s.k + j;
                ret = if batch.terminated[row] != 0 {
                    Some(rewards[row])
                } else if batch.truncated[row] != 0 {
                    None
                } else {
                    ret.map(|r| rewards[row] + gamma * r)
                };
                if let Some(r) = ret {
                    out.push((row, r));
                }
            }
        }
    }
    out.sort_unstable_by_key(|&(row, _)| row);
    out
}

/// One self-imitation minibatch: normalised s, a as sampled, R.
pub struct SilBatch<'a> {
    pub obs: &'a [f32],
    pub actions: &'a [f32],
    pub returns: &'a [f32],
}

#[derive(Clone, Debug, Default)]
pub struct SilWork {
    pw: MlpWork,
    vw: MlpWork,
    dmu: Vec<f32>,
    dv: Vec<f32>,
}

/// Loss terms of one minibatch (already weighted by w).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct SilTerms {
    pub policy_loss: f64,
    pub value_loss: f64,
    pub advantage: f64,
}

/// L_sil and ∂L_sil/∂θ; OVERWRITES `grads`.
pub fn loss_and_grad(
    ac: &ActorCritic,
    mb: &SilBatch<'_>,
    weight: f32,
    value_coef: f32,
    work: &mut SilWork,
    grads: &mut AcGrads,
) -> Result<SilTerms, PpoError> {
    let (a, n) = (ac.act_dim(), mb.returns.len());
    let v = ac.value.forward(mb.obs, n, &mut work.vw)?.to_vec();
    let mu = ac.policy.forward(mb.obs, n, &mut work.pw)?.to_vec();
    work.dmu.resize(n * a, 0.0);
    work.dv.resize(n, 0.0);
    grads.log_std.fill(0.0);
    let inv_n = 1.0 / n as f32;
    let mut t = SilTerms::default();
    for i in 0..n {
        let c = (mb.returns[i] - v[i]).max(0.0);
        let (act, m) = (&mb.actions[i * a..(i + 1) * a], &mu[i * a..(i + 1) * a]);
        t.policy_loss -= (dist::log_prob(act, m, &ac.log_std) * c) as f64;
        t.value_loss += (0.5 * c * c) as f64;
        t.advantage += c as f64;
        dist::log_prob_backward(
            act,
            m,
            &ac.log_std,
            -weight * c * inv_n,
            &mut work.dmu[i * a..(i + 1) * a],
            &mut grads.log_std,
        );
        // ∂(½ c²)/∂V = −c where c > 0.
        work.dv[i] = -weight * value_coef * c * inv_n;
    }
    ac.policy.backward(mb.obs, &work.dmu, &mut work.pw, &mut grads.policy, None)?;
    ac.value.backward(mb.obs, &work.dv, &mut work.vw, &mut grads.value, None)?;
    let nf = n as f64;
    Ok(SilTerms {
        policy_loss: weight as f64 * t.policy_loss / nf,
        value_loss: (weight * value_coef) as f64 * t.value_loss / nf,
        advantage: t.advantage / nf,
    })
}

#[cfg(test)]
mod tests;
