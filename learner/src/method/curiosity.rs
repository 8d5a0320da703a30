//! The intrinsic reward's model, chosen once from the config: the ICM (the paper's) or RND.
//! πe learns from it in M2/M3 (`explore.intrinsic`), πi beside its extrinsic reward under
//! `[bonus]`. Both are trained on the batch first and then give r_i from the trained model.

use anyhow::{Context, Result};
use rand_chacha::ChaCha8Rng;
use serde::Serialize;

use crate::config::{Config, Intrinsic};
use crate::method::icm::{Icm, IcmBatch, IcmStats};
use crate::method::rnd::{Rnd, RndStats};

/// Boxed: the models hold their buffers inline, and an `Algo` has one of them at most.
pub enum Curiosity {
    Icm(Box<Icm>),
    Rnd(Box<Rnd>),
}

/// What one training pass of the model reported.
#[derive(Clone, Copy, Debug, Serialize)]
pub enum CuriosityStats {
    Icm(IcmStats),
    Rnd(RndStats),
}

impl Curiosity {
    pub fn new(kind: Intrinsic, cfg: &Config, obs_dim: usize, act_dim: usize, seed: u64) -> Result<Curiosity> {
        Ok(match kind {
            Intrinsic::Icm => {
                Curiosity::Icm(Box::new(Icm::new(obs_dim, act_dim, cfg.icm.clone(), seed).context("building the ICM")?))
            }
            Intrinsic::Rnd => {
                Curiosity::Rnd(Box::new(Rnd::new(obs_dim, cfg.rnd.clone(), seed).context("building RND")?))
            }
        })
    }

    /// Trains on the transitions, then returns r_i of each from the trained model, unscaled.
    pub fn train_and_reward(&mut self, b: &IcmBatch<'_>) -> Result<(CuriosityStats, Vec<f32>)> {
        Ok(match self {
            Curiosity::Icm(icm) => {
                let s = icm.train(b).context("ICM update")?;
                (CuriosityStats::Icm(s), icm.rewards(b).context("ICM rewards")?)
            }
            Curiosity::Rnd(rnd) => {
                let s = rnd.train(b.next_obs).context("RND update")?;
                (CuriosityStats::Rnd(s), rnd.rewards(b.next_obs).context("RND rewards")?)
            }
        })
    }

    /// Whether r_i is scaled by the running std of its discounted return.
    pub fn normalize_reward(&self) -> bool {
        match self {
            Curiosity::Icm(icm) => icm.cfg.normalize_reward,
            Curiosity::Rnd(rnd) => rnd.cfg.normalize_reward,
        }
    }

    /// RMS of the ICM's features on the last batch it rewarded (a collapsing encoder shows
    /// there first); RND has no learned features.
    pub fn feature_rms(&self) -> Option<f64> {
        match self {
            Curiosity::Icm(icm) => Some(icm.feature_rms()),
            Curiosity::Rnd(_) => None,
        }
    }

    /// The optimiser steps refused for non-finite gradients.
    pub fn skipped(&self) -> crate::nn::Skipped {
        match self {
            Curiosity::Icm(icm) => icm.skipped(),
            Curiosity::Rnd(rnd) => rnd.skipped(),
        }
    }

    /// The model's name in metrics and errors.
    pub fn name(&self) -> &'static str {
        match self {
            Curiosity::Icm(_) => "icm",
            Curiosity::Rnd(_) => "rnd",
        }
    }

    /// The checkpoint file the model's tensors go to.
    pub fn file_name(&self) -> &'static str {
        match self {
            Curiosity::Icm(_) => "icm.safetensors",
            Curiosity::Rnd(_) => "rnd.safetensors",
        }
    }

    pub fn to_safetensors(&self) -> Result<Vec<u8>> {
        Ok(match self {
            Curiosity::Icm(icm) => icm.to_safetensors()?,
            Curiosity::Rnd(rnd) => rnd.to_safetensors()?,
        })
    }

    pub fn load_safetensors(&mut self, bytes: &[u8]) -> Result<()> {
        match self {
            Curiosity::Icm(icm) => icm.load_safetensors(bytes)?,
            Curiosity::Rnd(rnd) => rnd.load_safetensors(bytes)?,
        }
        Ok(())
    }

    pub fn shuffle_rng(&self) -> &ChaCha8Rng {
        match self {
            Curiosity::Icm(icm) => icm.shuffle_rng(),
            Curiosity::Rnd(rnd) => rnd.shuffle_rng(),
        }
    }

    pub fn set_shuffle_rng(&mut self, rng: ChaCha8Rng) {
        match self {
            Curiosity::Icm(icm) => icm.set_shuffle_rng(rng),
            Curiosity::Rnd(rnd) => rnd.set_shuffle_rng(rng),
        }
    }
}
