//! Golden inference cases for the Python actor: two policies (πi, πe) as the wire ships them, an
//! observation normaliser, raw observations and actions, and what the learner's own code computes
//! from them — normalised observations, both means, both log-probs and the selector's KL.
//! `tests/test_policy_golden.py` recomputes all of it with the actor's numpy code (1e-5).
//! Regenerate: `VALEX_REGEN_GOLDEN=1 cargo test --release -p valex-learner --test golden_policy`.

use std::path::PathBuf;

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde_json::{json, Value};
use valex_learner::{algo::policy_params, dist, nn::MlpWork, normalize::ObsNormalizer, ppo::ActorCritic};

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
    let obs_raw: Vec<f32> = (0..N * OBS).map(|i| if i % 17 == 0 { 80.0 } else { rng.random_range(-4.0f32..6.0) }).collect();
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
        .map(|n| dist::kl(&mean_i[n * ACT..(n + 1) * ACT], &pi_i.log_std, &mean_e[n * ACT..(n + 1) * ACT], &pi_e.log_std))
        .collect();
    json!({
        "about": "Policy inference case written by learner/tests/golden_policy.rs, checked by tests/test_policy_golden.py",
        "n": N, "obs_dim": OBS, "act_dim": ACT,
        "exploit": policy_params(&pi_i),
        "explore": policy_params(&pi_e),
        "obs_norm": {
            "mean": norm.rms.mean.iter().map(|&m| m as f32).collect::<Vec<_>>(),
            "var": norm.rms.var.iter().map(|&v| v as f32).collect::<Vec<_>>(),
            "eps": norm.eps as f32, "clip": norm.clip
        },
        "obs_raw": obs_raw, "actions": actions,
        "expected": { "obs": obs, "mean_i": mean_i, "mean_e": mean_e, "logp_i": logp_i, "logp_e": logp_e, "kl": kl }
    })
}

#[test]
fn golden_policy_case_is_current() {
    let path = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../tests/golden/numerics/policy_case.json");
    // Through text once, so both sides hold what a JSON reader sees.
    let fresh: Value = serde_json::from_str(&serde_json::to_string(&case()).unwrap()).unwrap();
    if std::env::var("VALEX_REGEN_GOLDEN").is_ok_and(|v| v == "1") {
        std::fs::create_dir_all(path.parent().unwrap()).unwrap();
        std::fs::write(&path, serde_json::to_string_pretty(&fresh).unwrap() + "\n").unwrap();
    }
    let text = std::fs::read_to_string(&path)
        .unwrap_or_else(|e| panic!("{}: {e}; regenerate with VALEX_REGEN_GOLDEN=1", path.display()));
    let stored: Value = serde_json::from_str(&text).unwrap();
    assert!(stored == fresh, "{} is stale: regenerate with VALEX_REGEN_GOLDEN=1 and rerun pytest", path.display());
}
