//! The actor-critic PPO trains: a Gaussian policy (MLP mean, state-independent log σ) and a
//! separate value MLP, CleanRL `ppo_continuous_action`'s architecture and initialisation, with
//! its safetensors form (the exported policy's and the checkpoint's).

use std::collections::HashMap;

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::nn::{io, load_tensors, save_tensors, Activation, LayerView, Mlp, MlpError, MlpWork, TensorIoError};
use crate::rl::dist;

#[derive(Debug, thiserror::Error)]
pub enum PpoError {
    #[error("batch field {what}: length {got}, expected {expected}")]
    Shape { what: &'static str, got: usize, expected: usize },
    #[error("batch field {0} holds a non-finite value")]
    NonFinite(&'static str),
    #[error("empty batch")]
    Empty,
    #[error(transparent)]
    Mlp(#[from] MlpError),
    #[error(transparent)]
    Io(#[from] TensorIoError),
}

/// Policy MLP obs→hidden→act (tanh, identity head, gains √2 / 0.01), state-independent log σ
/// (init 0), separate value MLP obs→hidden→1 (gains √2 / 1.0). Biases 0.
#[derive(Clone, Debug, PartialEq)]
pub struct ActorCritic {
    pub policy: Mlp,
    pub log_std: Vec<f32>,
    pub value: Mlp,
}

/// Gradients with the layout of [`ActorCritic`]'s three parameter tensors.
#[derive(Clone, Debug, PartialEq)]
pub struct AcGrads {
    pub policy: Vec<f32>,
    pub log_std: Vec<f32>,
    pub value: Vec<f32>,
}

impl ActorCritic {
    pub fn new(obs_dim: usize, act_dim: usize, hidden: &[usize], seed: u64) -> Result<Self, MlpError> {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let sizes = |out: usize| [&[obs_dim][..], hidden, &[out]].concat();
        let mut policy = Mlp::new(&sizes(act_dim), Activation::Tanh, Activation::Identity)?;
        let mut value = Mlp::new(&sizes(1), Activation::Tanh, Activation::Identity)?;
        // CleanRL builds the critic first, then the actor; order only matters for the stream.
        value.init_orthogonal(2f32.sqrt(), 1.0, &mut rng);
        policy.init_orthogonal(2f32.sqrt(), 0.01, &mut rng);
        Ok(ActorCritic { policy, log_std: vec![0.0; act_dim], value })
    }

    pub fn obs_dim(&self) -> usize {
        self.policy.in_dim()
    }

    pub fn act_dim(&self) -> usize {
        self.policy.out_dim()
    }

    pub fn zero_grads(&self) -> AcGrads {
        AcGrads {
            policy: vec![0.0; self.policy.num_params()],
            log_std: vec![0.0; self.log_std.len()],
            value: vec![0.0; self.value.num_params()],
        }
    }

    /// μ(s) for `obs (n, obs_dim)` (already normalised) → `(n, act_dim)`.
    pub fn policy_mean<'w>(&self, obs: &[f32], n: usize, work: &'w mut MlpWork) -> Result<&'w [f32], MlpError> {
        self.policy.forward(obs, n, work)
    }

    /// V(s) for `obs (n, obs_dim)` → `(n)`.
    pub fn values<'w>(&self, obs: &[f32], n: usize, work: &'w mut MlpWork) -> Result<&'w [f32], MlpError> {
        self.value.forward(obs, n, work)
    }

    /// Sample a ~ π(·|s) row by row into `actions (n, act_dim)` with log-probs into `logp (n)`.
    pub fn sample<R: Rng + ?Sized>(
        &self,
        obs: &[f32],
        n: usize,
        rng: &mut R,
        work: &mut MlpWork,
        actions: &mut [f32],
        logp: &mut [f32],
    ) -> Result<(), MlpError> {
        let a = self.act_dim();
        if actions.len() != n * a || logp.len() != n {
            return Err(MlpError::Len { what: "actions/logp", got: actions.len(), expected: n * a });
        }
        let mu = self.policy.forward(obs, n, work)?;
        for i in 0..n {
            let (m, out) = (&mu[i * a..(i + 1) * a], &mut actions[i * a..(i + 1) * a]);
            dist::sample(m, &self.log_std, rng, out);
            logp[i] = dist::log_prob(out, m, &self.log_std);
        }
        Ok(())
    }

    /// Named tensors of a buffer triple with this model's layout:
    /// `policy.{i}.weight|bias`, `policy.log_std`, `value.{i}.weight|bias`.
    pub fn named<'a>(&self, p: &'a [f32], ls: &'a [f32], v: &'a [f32]) -> Vec<(String, Vec<usize>, &'a [f32])> {
        let mut t = self.policy.named("policy", p);
        t.push(("policy.log_std".into(), vec![ls.len()], ls));
        t.extend(self.value.named("value", v));
        t
    }

    pub(super) fn arch_metadata(&self) -> HashMap<String, String> {
        let hidden: Vec<usize> = self.policy.layers().map(|l| l.out_dim).take(self.policy.num_layers() - 1).collect();
        HashMap::from([
            ("obs_dim".into(), self.obs_dim().to_string()),
            ("act_dim".into(), self.act_dim().to_string()),
            ("hidden".into(), serde_json::to_string(&hidden).unwrap_or_default()),
            ("activation".into(), Activation::Tanh.name().into()),
        ])
    }

    /// Parameters as safetensors bytes (policy export; architecture in the metadata).
    pub fn to_safetensors(&self) -> Result<Vec<u8>, TensorIoError> {
        save_tensors(&self.named(self.policy.params(), &self.log_std, self.value.params()), self.arch_metadata())
    }

    /// Rebuild from [`ActorCritic::to_safetensors`] bytes.
    pub fn from_safetensors(bytes: &[u8]) -> Result<Self, PpoError> {
        let (mut map, meta) = load_tensors(bytes)?;
        let get = |k: &str| meta.get(k).ok_or_else(|| TensorIoError::Metadata(k.into(), "missing".into()));
        let parse_err = |k: &str, e: String| TensorIoError::Metadata(k.into(), e);
        let obs: usize =
            get("obs_dim")?.parse().map_err(|e: std::num::ParseIntError| parse_err("obs_dim", e.to_string()))?;
        let act: usize =
            get("act_dim")?.parse().map_err(|e: std::num::ParseIntError| parse_err("act_dim", e.to_string()))?;
        let hidden: Vec<usize> =
            serde_json::from_str(get("hidden")?).map_err(|e| parse_err("hidden", e.to_string()))?;
        // The metadata is untrusted: before allocating a model of that size, require every
        // layer it implies to be present with that shape (so memory stays bounded by the input).
        let sizes = |out: usize| [&[obs][..], &hidden, &[out]].concat();
        for (net, sz) in [("policy", sizes(act)), ("value", sizes(1))] {
            for (i, w) in sz.windows(2).enumerate() {
                let name = format!("{net}.{i}.weight");
                let got = map.get(&name).map(|t| t.shape.clone());
                if got.as_deref() != Some(&[w[1], w[0]][..]) {
                    return Err(TensorIoError::Shape {
                        name,
                        got: got.unwrap_or_default(),
                        expected: vec![w[1], w[0]],
                    }
                    .into());
                }
            }
        }
        let mut ac = ActorCritic::new(obs, act, &hidden, 0)?;
        ac.load_tensor_map(&mut map)?;
        Ok(ac)
    }

    pub(super) fn load_tensor_map(&mut self, map: &mut io::TensorMap) -> Result<(), TensorIoError> {
        let mut p = vec![0.0; self.policy.num_params()];
        let mut v = vec![0.0; self.value.num_params()];
        self.policy.load_named("policy", map, &mut p)?;
        let ls = io::take(map, "policy.log_std", &[self.act_dim()])?;
        self.value.load_named("value", map, &mut v)?;
        self.policy.params_mut().copy_from_slice(&p);
        self.value.params_mut().copy_from_slice(&v);
        self.log_std = ls;
        Ok(())
    }

    /// Policy layers for the wire (W out×in row-major, b) — log σ is [`ActorCritic::log_std`].
    pub fn policy_layers(&self) -> Vec<LayerView<'_>> {
        self.policy.layers().collect()
    }
}
