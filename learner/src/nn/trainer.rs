//! The one training loop of every learned model (PPO's actor-critic, the ICM, the GAIL
//! discriminator): epochs over a seeded shuffle of the batch in minibatches, each step a global
//! gradient-norm clip and one Adam step over the model's parameter groups (skipped, and counted,
//! when the gradients are not finite: docs/design.md §2 "Bad numbers"); and the optimiser
//! state's safetensors I/O (`adam.m.<name>`, `adam.v.<name>`, metadata `adam_t`).
//!
//! Each model keeps its own loss and gradients; what is here is what they share, so that a change
//! to the loop (or a checkpoint format) is made once.

use std::collections::HashMap;

use rand::seq::SliceRandom;
use rand_chacha::ChaCha8Rng;

use super::io::TensorIoError;
use super::{clip_grad_norm, Adam, AdamConfig, AdamMoments};

/// A tensor to save: `(name, shape, data)`.
pub type Tensor<'a> = (String, Vec<usize>, &'a [f32]);

/// What a minibatch step tells the loop.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Flow {
    Continue,
    /// Stop after this epoch if this was its last minibatch (PPO's `target_kl`: the decision
    /// rests on the epoch's last minibatch).
    StopAfterEpoch,
}

/// The minibatch order: the generator that shuffles the rows (a checkpoint keeps its position,
/// so that a resumed run shuffles as an uninterrupted one) and the permutation's buffer.
#[derive(Clone, Debug)]
pub struct Minibatches {
    rng: ChaCha8Rng,
    idx: Vec<usize>,
}

impl Minibatches {
    pub fn new(rng: ChaCha8Rng) -> Minibatches {
        Minibatches { rng, idx: Vec::new() }
    }

    pub fn rng(&self) -> &ChaCha8Rng {
        &self.rng
    }

    pub fn set_rng(&mut self, rng: ChaCha8Rng) {
        self.rng = rng;
    }

    /// `epochs` passes over the rows `0..n`, each over a fresh shuffle of them (the permutation
    /// restarts from `0..n` at every call) cut into minibatches of `size` rows, the last one
    /// possibly smaller.
    /// `step` gets a minibatch's rows and the generator (GAIL draws its expert pairs from it).
    /// Returns the epochs completed; the first error ends the loop.
    pub fn run<E>(
        &mut self,
        n: usize,
        epochs: usize,
        size: usize,
        mut step: impl FnMut(&[usize], &mut ChaCha8Rng) -> Result<Flow, E>,
    ) -> Result<usize, E> {
        self.idx.clear();
        self.idx.extend(0..n);
        let mut done = 0;
        for _ in 0..epochs {
            self.idx.shuffle(&mut self.rng);
            let mut flow = Flow::Continue;
            for rows in self.idx.chunks(size.max(1)) {
                flow = step(rows, &mut self.rng)?;
            }
            done += 1;
            if flow == Flow::StopAfterEpoch {
                break;
            }
        }
        Ok(done)
    }
}

/// Copies rows `rows` of each `(source, width)` into the matching buffer, in order.
pub fn gather<const N: usize>(bufs: &mut [Vec<f32>; N], sources: [(&[f32], usize); N], rows: &[usize]) {
    for (buf, (src, w)) in bufs.iter_mut().zip(sources) {
        buf.clear();
        for &i in rows {
            buf.extend_from_slice(&src[i * w..(i + 1) * w]);
        }
    }
}

/// Adam over a model's parameter groups, one pair of moments per group.
#[derive(Clone, Debug, PartialEq)]
pub struct Optimizer {
    pub adam: Adam,
    pub moments: Vec<AdamMoments>,
    /// Steps skipped for non-finite gradients: in all, and in a row up to the last step.
    skipped: Skipped,
}

/// Optimiser steps refused for a non-finite gradient norm (docs/design.md §2 "Bad numbers").
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Skipped {
    pub total: u64,
    pub in_a_row: u32,
}

impl Optimizer {
    /// Fresh state for groups of `sizes` parameters.
    pub fn new(cfg: AdamConfig, sizes: &[usize]) -> Optimizer {
        let moments = sizes.iter().map(|&n| AdamMoments::zeros(n)).collect();
        Optimizer { adam: Adam::new(cfg), moments, skipped: Skipped::default() }
    }

    /// The steps [`Optimizer::step`] refused.
    pub fn skipped(&self) -> Skipped {
        self.skipped
    }

    /// Clips the gradients' global norm to `max_norm`, then one Adam step on every group
    /// (`params[i]` with `grads[i]`, in order); returns the norm before clipping. A non-finite
    /// norm (some gradient NaN or infinite) skips the step: parameters, moments and Adam's step
    /// count stay as they were, and [`Optimizer::skipped`] counts it; the caller decides when
    /// too many in a row end the run.
    pub fn step(&mut self, params: &mut [&mut [f32]], grads: &mut [&mut [f32]], max_norm: f32) -> f32 {
        debug_assert!(params.len() == self.moments.len() && grads.len() == self.moments.len());
        let norm = clip_grad_norm(grads, max_norm);
        if !norm.is_finite() {
            self.skipped.total += 1;
            self.skipped.in_a_row = self.skipped.in_a_row.saturating_add(1);
            return norm;
        }
        self.skipped.in_a_row = 0;
        self.adam.begin_step();
        for ((p, g), m) in params.iter_mut().zip(grads.iter()).zip(self.moments.iter_mut()) {
            self.adam.update(p, g, m);
        }
        norm
    }

    /// The moments as tensors named like the parameters they follow: `named(groups)` names
    /// flat vectors laid out as the parameter groups (the model's own naming), and each name
    /// gets the prefix `adam.m.` or `adam.v.`.
    pub fn moment_tensors<'a>(&'a self, named: impl Fn(&[&'a [f32]]) -> Vec<Tensor<'a>>) -> Vec<Tensor<'a>> {
        let m: Vec<&[f32]> = self.moments.iter().map(|x| x.m.as_slice()).collect();
        let v: Vec<&[f32]> = self.moments.iter().map(|x| x.v.as_slice()).collect();
        let prefixed =
            |pre: &'static str, t: Vec<Tensor<'a>>| t.into_iter().map(move |(n, s, d)| (format!("{pre}{n}"), s, d));
        prefixed("adam.m.", named(&m)).chain(prefixed("adam.v.", named(&v))).collect()
    }

    /// The step count, as metadata (`adam_t`).
    pub fn metadata(&self) -> HashMap<String, String> {
        HashMap::from([("adam_t".to_string(), self.adam.t.to_string())])
    }

    /// The state [`Optimizer::moment_tensors`] and [`Optimizer::metadata`] saved:
    /// `read(prefix)` returns the groups' flat vectors from the tensors named with that prefix.
    /// Returns the restored optimiser and leaves `self` as it was, so that a failed load changes
    /// nothing.
    pub fn read(
        &self,
        meta: &HashMap<String, String>,
        mut read: impl FnMut(&str) -> Result<Vec<Vec<f32>>, TensorIoError>,
    ) -> Result<Optimizer, TensorIoError> {
        let (m, v) = (read("adam.m.")?, read("adam.v.")?);
        let moments: Vec<AdamMoments> = m.into_iter().zip(v).map(|(m, v)| AdamMoments { m, v }).collect();
        if moments.len() != self.moments.len() || moments.iter().zip(&self.moments).any(|(a, b)| a.m.len() != b.m.len())
        {
            return Err(TensorIoError::Metadata("adam moments".into(), "groups differ from the model's".into()));
        }
        let t = meta
            .get("adam_t")
            .ok_or_else(|| TensorIoError::Metadata("adam_t".into(), "missing".into()))?
            .parse()
            .map_err(|e: std::num::ParseIntError| TensorIoError::Metadata("adam_t".into(), e.to_string()))?;
        Ok(Optimizer { adam: Adam { t, ..self.adam.clone() }, moments, skipped: self.skipped })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    #[test]
    fn epochs_cover_every_row_once_and_stop_only_on_the_epochs_last_minibatch() {
        let mut mb = Minibatches::new(ChaCha8Rng::seed_from_u64(3));
        let mut seen = Vec::new();
        let epochs = mb.run(10, 3, 4, |rows, _| -> Result<Flow, ()> {
            seen.push(rows.to_vec());
            Ok(Flow::Continue)
        });
        assert_eq!(epochs, Ok(3));
        assert_eq!(seen.iter().map(Vec::len).collect::<Vec<_>>(), [4, 4, 2, 4, 4, 2, 4, 4, 2]);
        let mut first: Vec<usize> = seen[..3].concat();
        first.sort();
        assert_eq!(first, (0..10).collect::<Vec<_>>());
        assert_ne!(seen[..3].concat(), seen[3..6].concat(), "each epoch reshuffles");
        // A stop asked for on a middle minibatch is not a stop; on the last one it is.
        let mut calls = 0;
        let done = mb.run(10, 5, 4, |_, _| -> Result<Flow, ()> {
            calls += 1;
            Ok(if calls % 3 == 2 || calls == 6 { Flow::StopAfterEpoch } else { Flow::Continue })
        });
        assert_eq!((done, calls), (Ok(2), 6));
    }

    #[test]
    fn a_non_finite_gradient_skips_the_step_and_is_counted() {
        let mut opt = Optimizer::new(AdamConfig::default(), &[2]);
        let mut p = vec![1.0f32, 2.0];
        opt.step(&mut [&mut p], &mut [&mut [0.5f32, -0.5][..]], 1.0);
        let (before, state) = (p.clone(), opt.clone());
        for bad in [f32::NAN, f32::INFINITY, f32::NEG_INFINITY] {
            let norm = opt.step(&mut [&mut p], &mut [&mut [0.5f32, bad][..]], 1.0);
            assert!(!norm.is_finite());
            // Before: Adam wrote NaN into the parameters and both moments.
            assert_eq!(p, before, "no parameter changed");
            assert_eq!((&opt.moments, opt.adam.t), (&state.moments, state.adam.t), "nor the moments or step count");
        }
        assert_eq!(opt.skipped(), Skipped { total: 3, in_a_row: 3 });
        opt.step(&mut [&mut p], &mut [&mut [0.5f32, -0.5][..]], 1.0);
        assert_eq!(opt.skipped(), Skipped { total: 3, in_a_row: 0 }, "a finite step ends the streak");
        assert!(p.iter().all(|x| x.is_finite()) && p != before);
    }

    #[test]
    fn moments_round_trip_by_name_and_a_wrong_shape_is_refused() {
        let mut opt = Optimizer::new(AdamConfig::default(), &[3, 2]);
        let (mut p0, mut p1) = (vec![1.0f32; 3], vec![2.0f32; 2]);
        let (mut g0, mut g1) = (vec![0.5f32, -1.0, 2.0], vec![3.0f32, 0.1]);
        let norm = opt.step(&mut [&mut p0, &mut p1], &mut [&mut g0, &mut g1], 1.0);
        assert!((norm - (0.25f32 + 1.0 + 4.0 + 9.0 + 0.01).sqrt()).abs() < 1e-5);
        let tensors = opt.moment_tensors(|g| vec![("a".to_string(), vec![3], g[0]), ("b".to_string(), vec![2], g[1])]);
        let names: Vec<&str> = tensors.iter().map(|(n, _, _)| n.as_str()).collect();
        assert_eq!(names, ["adam.m.a", "adam.m.b", "adam.v.a", "adam.v.b"]);
        let by_name = |pre: &str| -> Result<Vec<Vec<f32>>, TensorIoError> {
            Ok(["a", "b"]
                .iter()
                .map(|n| tensors.iter().find(|(k, _, _)| *k == format!("{pre}{n}")).unwrap().2.to_vec())
                .collect())
        };
        let fresh = Optimizer::new(AdamConfig::default(), &[3, 2]);
        assert_eq!(fresh.read(&opt.metadata(), by_name).unwrap(), opt);
        let other = Optimizer::new(AdamConfig::default(), &[2, 3]);
        assert!(other.read(&opt.metadata(), by_name).is_err());
        assert!(fresh.read(&HashMap::new(), by_name).is_err(), "adam_t is required");
    }
}
