//! Learner types ↔ protocol types: the Weights actors act with, and the run's spaces from an
//! actor's Hello. Nothing here computes; the protocol crate owns the bytes.

use valex_protocol::{Activation as WireActivation, Dense, Hello, ObsNorm, PolicyParams, RolloutPlan, Weights};

use crate::method::ppo::ActorCritic;
use crate::method::{Algo, Spaces};
use crate::nn::Activation;

/// What actors need to act with the current policies of `algo`.
pub fn weights(algo: &Algo, version: u64, plan: RolloutPlan) -> Weights {
    let (spaces, norm) = (algo.spaces(), algo.obs_norm());
    Weights {
        version,
        method: algo.method(),
        lambda: algo.lambda(),
        segment: algo.segment(),
        obs_dim: spaces.obs_dim as u32,
        act_dim: spaces.act_dim as u32,
        act_low: spaces.act_low.clone(),
        act_high: spaces.act_high.clone(),
        obs_norm: ObsNorm {
            mean: norm.rms.mean.iter().map(|&m| m as f32).collect(),
            var: norm.rms.var.iter().map(|&v| v as f32).collect(),
            eps: norm.eps as f32,
            clip: norm.clip,
        },
        plan,
        exploit: policy_params(algo.exploit_policy()),
        explore: algo.explore_policy().map(policy_params),
    }
}

/// The run's spaces as an actor's Hello states them.
pub fn spaces(hello: &Hello) -> Spaces {
    Spaces {
        env_id: hello.env_id.clone(),
        obs_dim: hello.obs_dim as usize,
        obs_layout: hello.obs_layout.clone(),
        act_dim: hello.act_dim as usize,
        act_low: hello.act_low.clone(),
        act_high: hello.act_high.clone(),
    }
}

fn wire_activation(a: Activation) -> WireActivation {
    match a {
        Activation::Identity => WireActivation::Identity,
        Activation::Tanh => WireActivation::Tanh,
        Activation::Relu => WireActivation::Relu,
    }
}

/// The policy half of an actor-critic, as the wire carries it.
pub fn policy_params(ac: &ActorCritic) -> PolicyParams {
    PolicyParams {
        layers: ac
            .policy_layers()
            .into_iter()
            .map(|l| Dense {
                in_dim: l.in_dim as u32,
                out_dim: l.out_dim as u32,
                activation: wire_activation(l.activation),
                weight: l.weight.to_vec(),
                bias: l.bias.to_vec(),
            })
            .collect(),
        log_std: ac.log_std.clone(),
    }
}

#[cfg(test)]
mod tests {
    //! What Weights ship from an `Algo`, and the golden inference case for the Python actor: πi and πe as the wire ships them
    //! ([`policy_params`]), an observation normaliser, raw observations and actions, and what the
    //! learner computes from them — normalised observations, both means, both log-probs, the
    //! selector's KL and its choices at a λ inside the case's range of D. `tests/test_policy_golden.py` recomputes it with the actor's numpy code.
    use super::policy_params;
    use crate::method::ppo::ActorCritic;
    use crate::method::{Algo, Spaces};
    use crate::nn::MlpWork;
    use crate::rl::{dist, normalize::ObsNormalizer};
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;
    use serde_json::{json, Value};
    use valex_protocol::RolloutPlan;

    const N: usize = 16;
    const OBS: usize = 11;
    const ACT: usize = 3;

    fn case() -> Value {
        let mut rng = ChaCha8Rng::seed_from_u64(20261214);
        let mut pi_i = ActorCritic::new(OBS, ACT, &[64, 64], 1).unwrap();
        let mut pi_e = ActorCritic::new(OBS, ACT, &[64, 64], 2).unwrap();
        // Trained policies are not at their initialisation: perturb so outputs are far from 0 and
        // tanh works in its non-linear range.
        for ac in [&mut pi_i, &mut pi_e] {
            for p in ac.policy.params_mut() {
                *p += rng.random_range(-0.3f32..0.3);
            }
            for l in ac.log_std.iter_mut() {
                *l = rng.random_range(-1.0f32..0.5);
            }
        }
        let mut norm = ObsNormalizer::new(OBS);
        let stats: Vec<f32> = (0..200 * OBS).map(|_| rng.random_range(-3.0f32..5.0)).collect();
        norm.update(&stats).unwrap();
        // Some observations far outside the statistics, so the ±clip is exercised.
        let obs_raw: Vec<f32> =
            (0..N * OBS).map(|i| if i % 17 == 0 { 80.0 } else { rng.random_range(-4.0f32..6.0) }).collect();
        let actions: Vec<f32> = (0..N * ACT).map(|_| rng.random_range(-1.5f32..1.5)).collect();

        let mut obs = vec![0f32; N * OBS];
        norm.normalize(&obs_raw, &mut obs).unwrap();
        let mut work = MlpWork::default();
        let mean_i = pi_i.policy_mean(&obs, N, &mut work).unwrap().to_vec();
        let mean_e = pi_e.policy_mean(&obs, N, &mut work).unwrap().to_vec();
        let rows = |m: &[f32], ls: &[f32]| -> Vec<f32> {
            (0..N).map(|n| dist::log_prob(&actions[n * ACT..(n + 1) * ACT], &m[n * ACT..(n + 1) * ACT], ls)).collect()
        };
        let logp_i = rows(&mean_i, &pi_i.log_std);
        let logp_e = rows(&mean_e, &pi_e.log_std);
        let kl: Vec<f64> = (0..N)
            .map(|n| {
                dist::kl(&mean_i[n * ACT..(n + 1) * ACT], &pi_i.log_std, &mean_e[n * ACT..(n + 1) * ACT], &pi_e.log_std)
            })
            .collect();
        // λ between two of the case's D values, far from both (no float rounding can flip a
        // choice), so the selector's choices are part of the case.
        let mut sorted = kl.clone();
        sorted.sort_by(f64::total_cmp);
        let lambda = (0.5 * (sorted[N / 2 - 1] + sorted[N / 2])) as f32;
        let selected: Vec<u8> = kl.iter().map(|&d| crate::method::selector::choose(d, lambda)).collect();
        json!({
            "about": "Policy inference case written by learner/src/wire.rs (tests), checked by tests/test_policy_golden.py",
            "n": N, "obs_dim": OBS, "act_dim": ACT,
            "exploit": policy_params(&pi_i),
            "explore": policy_params(&pi_e),
            "obs_norm": {
                "mean": norm.rms.mean.iter().map(|&m| m as f32).collect::<Vec<_>>(),
                "var": norm.rms.var.iter().map(|&v| v as f32).collect::<Vec<_>>(),
                "eps": norm.eps as f32, "clip": norm.clip
            },
            "obs_raw": obs_raw, "actions": actions, "lambda": lambda,
            "expected": { "obs": obs, "mean_i": mean_i, "mean_e": mean_e, "logp_i": logp_i, "logp_e": logp_e, "kl": kl, "selected": selected }
        })
    }

    #[test]
    fn weights_ship_the_selectors_lambda_and_segment() {
        let cfg = crate::config::Config::parse(
            "[run]\nname = \"w\"\nmethod = \"m2\"\ntotal_steps = 4096\n[env]\nid = \"Test-v0\"\n\
             [selector]\nlambda = 0.25\nsegment = 16\n",
        )
        .unwrap();
        cfg.validate().unwrap();
        let spaces = Spaces {
            env_id: "Test-v0".into(),
            obs_dim: 3,
            obs_layout: String::new(),
            act_dim: 2,
            act_low: vec![-1.0; 2],
            act_high: vec![1.0; 2],
        };
        let algo = Algo::new(&cfg, spaces).unwrap();
        let w = super::weights(&algo, 7, RolloutPlan { steps_per_chunk: 16, sync: true });
        assert_eq!((w.version, w.lambda, w.segment), (7, 0.25, 16));
        assert!(w.explore.is_some());
    }

    #[test]
    fn golden_actor_policy_case() {
        // Through text once, so both sides hold what a JSON reader sees.
        let fresh: Value = serde_json::from_str(&case().to_string()).unwrap();
        crate::method::golden::check_or_regenerate("actor_policy_case.json", &fresh);
    }
}
