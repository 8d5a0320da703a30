//! Golden case files shared with the numpy side (docs/design.md §4 "Golden vectors"): Rust writes them,
//! pytest recomputes them from the equations. A test here fails when a committed file no longer
//! matches what the code computes; `VALEX_REGEN_GOLDEN=1` rewrites it instead.
//!
//! Files (under `tests/golden/numerics/`): `ppo_case.json` (written by `ppo::tests`, checked by
//! `tests/test_ppo_reference.py`) and `policy_case.json` (below, checked by
//! `tests/test_policy_reference.py`): MLP forward, Gaussian log-prob and entropy, selector KL.

use serde_json::Value;
use std::path::PathBuf;

fn path(name: &str) -> PathBuf {
    std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../tests/golden/numerics").join(name)
}

/// Same structure, and every number within 1e-5 relative + 1e-6 absolute (faer's runtime SIMD
/// dispatch may move the last bits between CPUs; any change to an equation moves far more).
fn json_close(a: &Value, b: &Value, at: &str) -> Result<(), String> {
    match (a, b) {
        (Value::Number(x), Value::Number(y)) => {
            let (x, y) = (x.as_f64().unwrap_or(f64::NAN), y.as_f64().unwrap_or(f64::NAN));
            if (x - y).abs() <= 1e-5 * x.abs().max(y.abs()) + 1e-6 {
                Ok(())
            } else {
                Err(format!("{at}: {x} vs {y}"))
            }
        }
        (Value::Array(x), Value::Array(y)) if x.len() == y.len() => {
            x.iter().zip(y).enumerate().try_for_each(|(i, (p, q))| json_close(p, q, &format!("{at}[{i}]")))
        }
        (Value::Object(x), Value::Object(y)) if x.len() == y.len() => x
            .iter()
            .try_for_each(|(k, p)| json_close(p, y.get(k).ok_or(format!("{at}.{k} missing"))?, &format!("{at}.{k}"))),
        _ if a == b => Ok(()),
        _ => Err(format!("{at}: {a} vs {b}")),
    }
}

/// Compare `fresh` with the committed file `name`, or rewrite it under `VALEX_REGEN_GOLDEN=1`.
pub(crate) fn check_or_regenerate(name: &str, fresh: &Value) {
    let p = path(name);
    if std::env::var("VALEX_REGEN_GOLDEN").is_ok_and(|v| v == "1") {
        std::fs::create_dir_all(p.parent().expect("golden dir")).expect("create golden dir");
        std::fs::write(&p, serde_json::to_string_pretty(fresh).expect("json") + "\n").expect("write golden");
        eprintln!("wrote {}", p.display());
        return;
    }
    let text = std::fs::read_to_string(&p)
        .unwrap_or_else(|e| panic!("{}: {e}; regenerate with VALEX_REGEN_GOLDEN=1", p.display()));
    let committed: Value = serde_json::from_str(&text).expect("golden file is JSON");
    if let Err(e) = json_close(fresh, &committed, "") {
        panic!("{} is stale ({e}); regenerate with VALEX_REGEN_GOLDEN=1 and rerun pytest", p.display());
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::method::ppo::ActorCritic;
    use crate::nn::MlpWork;
    use crate::rl::dist;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;
    use rand_distr::StandardNormal;

    /// πi and πe as the actor would receive them, at the real obs/action sizes (17, 6) but
    /// 16-16 hidden layers to keep the committed file small (same code paths as 64-64);
    /// observations span the clip range ±10 so tanh saturation is covered; actions from πi.
    fn policy_case() -> Value {
        let (obs_dim, act_dim, n) = (17, 6, 8);
        let mut rng = ChaCha8Rng::seed_from_u64(77);
        let mut pi = ActorCritic::new(obs_dim, act_dim, &[16, 16], 1).expect("model");
        let mut pe = ActorCritic::new(obs_dim, act_dim, &[16, 16], 2).expect("model");
        // Head gain 1 so μ carries signal (the CleanRL 0.01 head gives μ ≈ 0).
        pi.policy.init_orthogonal(2f32.sqrt(), 1.0, &mut rng);
        pe.policy.init_orthogonal(2f32.sqrt(), 1.0, &mut rng);
        pi.log_std = (0..act_dim).map(|j| -0.5 + 0.15 * j as f32).collect();
        pe.log_std = (0..act_dim).map(|j| 0.3 - 0.2 * j as f32).collect();
        let obs: Vec<f32> = (0..n * obs_dim)
            .map(|i| {
                let z: f32 = rng.sample(StandardNormal);
                if i % 7 == 0 {
                    (4.0 * z).clamp(-10.0, 10.0)
                } else {
                    z
                }
            })
            .collect();
        let mut w = MlpWork::default();
        let mut actions = vec![0.0; n * act_dim];
        let mut logp_i = vec![0.0; n];
        pi.sample(&obs, n, &mut rng, &mut w, &mut actions, &mut logp_i).expect("sample");
        let mu_i = pi.policy_mean(&obs, n, &mut w).expect("fwd").to_vec();
        let mu_e = pe.policy_mean(&obs, n, &mut w).expect("fwd").to_vec();
        let values_i = pi.values(&obs, n, &mut w).expect("fwd").to_vec();
        let rows = |m: &[f32], i: usize| m[i * act_dim..(i + 1) * act_dim].to_vec();
        let logp_e: Vec<f32> =
            (0..n).map(|i| dist::log_prob(&rows(&actions, i), &rows(&mu_e, i), &pe.log_std)).collect();
        let kl: Vec<f64> =
            (0..n).map(|i| dist::kl(&rows(&mu_i, i), &pi.log_std, &rows(&mu_e, i), &pe.log_std)).collect();
        let layers = |m: &crate::nn::Mlp| -> Value {
            m.layers()
                .map(|l| {
                    serde_json::json!({"in_dim": l.in_dim, "out_dim": l.out_dim, "activation": l.activation.name(),
                                       "weight": l.weight, "bias": l.bias})
                })
                .collect()
        };
        serde_json::json!({
            "about": "Policy forward / Gaussian / KL case written by valex-learner (learner/src/method/golden.rs); checked by tests/test_policy_reference.py. Regenerate: VALEX_REGEN_GOLDEN=1 cargo test --release -p valex-learner --lib golden",
            "n": n, "obs_dim": obs_dim, "act_dim": act_dim,
            "pi": {"policy": layers(&pi.policy), "log_std": pi.log_std, "value": layers(&pi.value)},
            "pe": {"policy": layers(&pe.policy), "log_std": pe.log_std},
            "obs": obs, "actions": actions,
            "expected": {
                "mu_i": mu_i, "mu_e": mu_e, "values_i": values_i,
                "logp_i": logp_i, "logp_e": logp_e,
                "entropy_i": dist::entropy(&pi.log_std), "entropy_e": dist::entropy(&pe.log_std),
                "kl_i_e": kl,
            },
        })
    }

    #[test]
    fn golden_policy_case_is_current() {
        check_or_regenerate("policy_case.json", &policy_case());
    }

    #[test]
    fn json_close_detects_changes() {
        let a = serde_json::json!({"x": [1.0, 2.0], "s": "k"});
        assert!(json_close(&a, &a, "").is_ok());
        assert!(json_close(&a, &serde_json::json!({"x": [1.0, 2.001], "s": "k"}), "").is_err());
        assert!(json_close(&a, &serde_json::json!({"x": [1.0], "s": "k"}), "").is_err());
        assert!(json_close(&a, &serde_json::json!({"x": [1.0, 2.0], "s": "j"}), "").is_err());
    }
}
