//! A second value head for πi: V_i, the value of the intrinsic return, for PPO + RND's two-head
//! objective (`bonus.kind = "rnd"`; Burda et al. 2019, §2.3). It is a value MLP of πi's own
//! architecture with its own Adam, trained on the same batch with the same epochs, minibatch
//! count, learning rate, gradient clip and clipped value loss as πi's value MLP
//! (`ppo::value_loss_and_grad`): the valex actor-critic keeps policy and value in separate MLPs,
//! so a second head is a second value MLP.

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

use crate::config::PpoConfig;
use crate::method::ppo::{value_loss_and_grad, PpoError};
use crate::nn::{
    self, io, load_tensors, save_tensors, Activation, AdamConfig, Flow, Minibatches, Mlp, MlpWork, Optimizer,
    TensorIoError,
};

#[derive(Clone, Debug)]
pub struct Critic {
    pub value: Mlp,
    cfg: PpoConfig,
    opt: Optimizer,
    minibatches: Minibatches,
    grads: Vec<f32>,
    work: MlpWork,
    dv: Vec<f32>,
    gather: [Vec<f32>; 3],
}

impl Critic {
    /// obs → `cfg.hidden` → 1, tanh, orthogonal gains √2 / 1.0 (the actor-critic's value MLP).
    pub fn new(obs_dim: usize, cfg: &PpoConfig, seed: u64) -> Result<Critic, PpoError> {
        let sizes = [&[obs_dim][..], &cfg.hidden, &[1]].concat();
        let mut value = Mlp::new(&sizes, Activation::Tanh, Activation::Identity)?;
        value.init_orthogonal(2f32.sqrt(), 1.0, &mut ChaCha8Rng::seed_from_u64(seed));
        let adam = AdamConfig { lr: cfg.learning_rate, eps: cfg.adam_eps, ..AdamConfig::default() };
        Ok(Critic {
            grads: vec![0.0; value.num_params()],
            opt: Optimizer::new(adam, &[value.num_params()]),
            minibatches: Minibatches::new(ChaCha8Rng::seed_from_u64(seed ^ 0x5649_4e54_5348_5546)),
            value,
            cfg: cfg.clone(),
            work: MlpWork::default(),
            dv: Vec::new(),
            gather: Default::default(),
        })
    }

    pub fn values(&mut self, obs: &[f32], n: usize) -> Result<Vec<f32>, PpoError> {
        Ok(self.value.forward(obs, n, &mut self.work)?.to_vec())
    }

    pub fn set_lr(&mut self, lr: f32) {
        self.opt.adam.set_lr(lr);
    }

    pub fn shuffle_rng(&self) -> &ChaCha8Rng {
        self.minibatches.rng()
    }

    pub fn set_shuffle_rng(&mut self, rng: ChaCha8Rng) {
        self.minibatches.set_rng(rng);
    }

    /// `update_epochs` passes of the clipped value loss toward `returns`; returns the mean
    /// ½-squared error over the minibatches (as `value_loss` in PPO's stats).
    pub fn train(&mut self, obs: &[f32], returns: &[f32], old_values: &[f32]) -> Result<f64, PpoError> {
        let (n, d) = (returns.len(), self.value.in_dim());
        if n == 0 || obs.len() != n * d || old_values.len() != n {
            return Err(PpoError::Shape { what: "intrinsic value batch", got: obs.len(), expected: n * d });
        }
        if returns.iter().chain(old_values).any(|x| !x.is_finite()) {
            return Err(PpoError::NonFinite("intrinsic returns"));
        }
        let size = (n / self.cfg.num_minibatches.max(1)).max(1);
        let mut gather = std::mem::take(&mut self.gather);
        let (value, cfg, opt, work, dv, grads) =
            (&mut self.value, &self.cfg, &mut self.opt, &mut self.work, &mut self.dv, &mut self.grads);
        let (mut loss, mut steps) = (0.0, 0usize);
        let result = self.minibatches.run(n, cfg.update_epochs, size, |rows, _| {
            nn::gather(&mut gather, [(obs, d), (returns, 1), (old_values, 1)], rows);
            let [o, r, v] = &gather;
            loss += 0.5 * value_loss_and_grad(value, o, r, v, cfg, work, dv)? / rows.len() as f64;
            value.backward(o, dv, work, grads, None)?;
            opt.step(&mut [value.params_mut()], &mut [grads.as_mut_slice()], cfg.max_grad_norm);
            steps += 1;
            Ok::<_, PpoError>(Flow::Continue)
        });
        self.gather = gather;
        result?;
        Ok(loss / steps.max(1) as f64)
    }

    /// Parameters (`value.{i}.weight|bias`) and Adam state.
    /// The optimiser steps refused for non-finite gradients.
    pub fn skipped(&self) -> crate::nn::Skipped {
        self.opt.skipped()
    }

    pub fn to_safetensors(&self) -> Result<Vec<u8>, TensorIoError> {
        let mut t = self.value.named("value", self.value.params());
        t.extend(self.opt.moment_tensors(|g| self.value.named("value", g[0])));
        save_tensors(&t, self.opt.metadata())
    }

    /// Restores what [`Critic::to_safetensors`] wrote; on error nothing is changed.
    pub fn load_safetensors(&mut self, bytes: &[u8]) -> Result<(), PpoError> {
        let (mut map, meta) = load_tensors(bytes)?;
        let read = |net: &Mlp, map: &mut io::TensorMap, name: &str| -> Result<Vec<f32>, TensorIoError> {
            let mut flat = vec![0.0; net.num_params()];
            net.load_named(name, map, &mut flat)?;
            Ok(flat)
        };
        let params = read(&self.value, &mut map, "value")?;
        let opt = self.opt.read(&meta, |pre| Ok(vec![read(&self.value, &mut map, &format!("{pre}value"))?]))?;
        self.value.params_mut().copy_from_slice(&params);
        self.opt = opt;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Trained toward fixed returns the value error falls, and a saved critic continues exactly.
    #[test]
    fn learns_returns_and_round_trips() {
        let cfg = PpoConfig { hidden: vec![8], num_minibatches: 4, update_epochs: 4, ..PpoConfig::default() };
        let mut c = Critic::new(2, &cfg, 3).unwrap();
        c.set_lr(1e-2);
        let obs: Vec<f32> = (0..64).map(|i| (i as f32 / 32.0) - 1.0).collect();
        let returns: Vec<f32> = obs.chunks(2).map(|o| 2.0 * o[0] - o[1]).collect();
        let mse = |c: &mut Critic| {
            let v = c.values(&obs, 32).unwrap();
            v.iter().zip(&returns).map(|(v, r)| ((v - r) * (v - r)) as f64).sum::<f64>() / 32.0
        };
        let before = mse(&mut c);
        for _ in 0..30 {
            let old = c.values(&obs, 32).unwrap();
            c.train(&obs, &returns, &old).unwrap();
        }
        assert!(mse(&mut c) < 0.1 * before, "{before} -> {}", mse(&mut c));
        let mut other = Critic::new(2, &cfg, 9).unwrap();
        other.load_safetensors(&c.to_safetensors().unwrap()).unwrap();
        other.set_shuffle_rng(c.shuffle_rng().clone());
        other.set_lr(1e-2);
        let old = c.values(&obs, 32).unwrap();
        assert_eq!(c.train(&obs, &returns, &old).unwrap(), other.train(&obs, &returns, &old).unwrap());
        assert_eq!(c.value, other.value);
        assert!(c.train(&obs, &returns[1..], &old).is_err());
    }
}
