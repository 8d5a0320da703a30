//! PPO tests: finite-difference gradient check of the full loss (covering the clipped,
//! dual-clipped and value-clipped regions), the golden case shared with the numpy reference
//! (`tests/test_ppo_reference.py`), save/load, and a learning test.
#![allow(clippy::needless_range_loop)] // finite differences index several arrays by one parameter

use super::*;
use crate::nn::Mlp;
use crate::rl::gae::gae;
use rand::Rng;
use rand_distr::{Distribution, StandardNormal, Uniform};

struct Case {
    ac: ActorCritic,
    cfg: PpoConfig,
    obs: Vec<f32>,
    actions: Vec<f32>,
    blogp: Vec<f32>,
    adv: Vec<f32>,
    ret: Vec<f32>,
    oldv: Vec<f32>,
}

impl Case {
    fn batch(&self) -> PpoBatch<'_> {
        PpoBatch {
            obs: &self.obs,
            actions: &self.actions,
            behavior_logp: &self.blogp,
            advantages: &self.adv,
            returns: &self.ret,
            old_values: &self.oldv,
        }
    }
}

const N: usize = 24;
const OBS: usize = 4;
const ACT: usize = 2;

/// A deterministic case whose ratios span [e^-1.5, e^1.5] (so every region of the clipped and
/// dual-clipped surrogate is hit) and whose old values sit up to ±0.6 from V (value clipping).
fn make_case() -> Case {
    let mut rng = ChaCha8Rng::seed_from_u64(2024);
    let mut ac = ActorCritic::new(OBS, ACT, &[8, 8], 17).unwrap();
    // A policy head with gain 1 and nonzero biases so every parameter carries gradient signal.
    ac.policy.init_orthogonal(2f32.sqrt(), 1.0, &mut rng);
    let u = Uniform::new(-0.5f32, 0.5).unwrap();
    for m in [&mut ac.policy, &mut ac.value] {
        for l in 0..m.num_layers() {
            let lv = m.layer(l).unwrap();
            let w = lv.weight.to_vec();
            let b: Vec<f32> = (0..lv.out_dim).map(|_| u.sample(&mut rng)).collect();
            m.set_layer(l, &w, &b).unwrap();
        }
    }
    ac.log_std = vec![-0.3, 0.2];
    let normal = |rng: &mut ChaCha8Rng| -> f32 { rng.sample(StandardNormal) };
    let obs: Vec<f32> = (0..N * OBS).map(|_| normal(&mut rng)).collect();
    let mut work = MlpWork::default();
    let mut actions = vec![0.0; N * ACT];
    let mut logp = vec![0.0; N];
    ac.sample(&obs, N, &mut rng, &mut work, &mut actions, &mut logp).unwrap();
    // Kinks of the loss (r = 1 ± ε, r = c, |V − V_old| = ε) are kept ≥ 0.03 away so central
    // differences never straddle one: r = exp(shift) exactly at these parameters.
    let shift = Uniform::new(-1.5f32, 1.5).unwrap();
    let kinks = [0.8f32.ln(), 1.2f32.ln(), 3.0f32.ln()];
    let blogp: Vec<f32> = logp.iter().map(|l| l - draw_away(&mut rng, shift, &kinks)).collect();
    let adv: Vec<f32> = (0..N).map(|_| 0.5 + normal(&mut rng)).collect();
    let v = ac.values(&obs, N, &mut work).unwrap().to_vec();
    let ret: Vec<f32> = v.iter().map(|v| v + normal(&mut rng)).collect();
    let off = Uniform::new(-0.6f32, 0.6).unwrap();
    let oldv: Vec<f32> = v.iter().map(|v| v + draw_away(&mut rng, off, &[-0.2, 0.2])).collect();
    let cfg = PpoConfig { ent_coef: 0.01, ..PpoConfig::default() };
    Case { ac, cfg, obs, actions, blogp, adv, ret, oldv }
}

fn draw_away(rng: &mut ChaCha8Rng, d: Uniform<f32>, kinks: &[f32]) -> f32 {
    loop {
        let x = d.sample(rng);
        if kinks.iter().all(|k| (x - k).abs() > 0.03) {
            return x;
        }
    }
}

/// Region counts of the case (computed independently of `loss_and_grad`): proves the case
/// exercises every branch, so a wrong branch cannot hide behind an untested region.
fn regions(c: &Case) -> [usize; 4] {
    let mut w = MlpWork::default();
    let mu = c.ac.policy_mean(&c.obs, N, &mut w).unwrap().to_vec();
    let v = c.ac.values(&c.obs, N, &mut w).unwrap().to_vec();
    let m = c.adv.iter().sum::<f32>() / N as f32;
    let s = (c.adv.iter().map(|a| (a - m).powi(2)).sum::<f32>() / (N - 1) as f32).sqrt();
    let [mut clipped, mut dual, mut unclipped, mut vclip] = [0; 4];
    for i in 0..N {
        let r = (dist::log_prob(&c.actions[i * ACT..][..ACT], &mu[i * ACT..][..ACT], &c.ac.log_std) - c.blogp[i]).exp();
        let a = (c.adv[i] - m) / s;
        if a < 0.0 && r > 3.0 {
            dual += 1;
        } else if (a > 0.0 && r > 1.2) || (a < 0.0 && r < 0.8) {
            clipped += 1;
        } else {
            unclipped += 1;
        }
        let vc = c.oldv[i] + (v[i] - c.oldv[i]).clamp(-0.2, 0.2);
        vclip += ((vc - c.ret[i]).powi(2) > (v[i] - c.ret[i]).powi(2)) as usize;
    }
    [unclipped, clipped, dual, vclip]
}

fn loss_of(ac: &ActorCritic, c: &Case) -> f64 {
    let mut g = ac.zero_grads();
    loss_and_grad(ac, &c.batch(), &c.cfg, &mut PpoWork::default(), &mut g).unwrap().loss
}

#[test]
fn case_covers_every_region() {
    let [unclipped, clipped, dual, vclip] = regions(&make_case());
    assert!(unclipped >= 2 && clipped >= 2 && dual >= 1 && vclip >= 2, "{unclipped} {clipped} {dual} {vclip}");
}

/// Central differences (h = 2e-3) on every parameter of policy, log σ and value.
/// Criterion per element: |fd − an| ≤ 1e-3·max(|fd|,|an|) + 3e-4·‖an‖∞, and
/// ‖fd − an‖/‖an‖ < 1e-3 per tensor.
#[test]
fn gradcheck_ppo_loss_all_regions() {
    let c = make_case();
    let mut g = c.ac.zero_grads();
    loss_and_grad(&c.ac, &c.batch(), &c.cfg, &mut PpoWork::default(), &mut g).unwrap();
    let h = 2e-3f32;
    let fd = |which: usize, i: usize| -> f64 {
        let mut acs = [c.ac.clone(), c.ac.clone()];
        for (ac, s) in acs.iter_mut().zip([h, -h]) {
            match which {
                0 => ac.policy.params_mut()[i] += s,
                1 => ac.log_std[i] += s,
                _ => ac.value.params_mut()[i] += s,
            }
        }
        (loss_of(&acs[0], &c) - loss_of(&acs[1], &c)) / (2.0 * h as f64)
    };
    for (which, name, an) in [(0, "policy", &g.policy), (1, "log_std", &g.log_std), (2, "value", &g.value)] {
        let inf = an.iter().fold(0.0f64, |m, &v| m.max((v as f64).abs()));
        assert!(inf > 1e-3, "{name}: gradient must not vanish in the test case");
        let (mut num, mut den) = (0.0, 0.0);
        for (i, &a) in an.iter().enumerate() {
            let (a, f) = (a as f64, fd(which, i));
            let tol = 1e-3 * a.abs().max(f.abs()) + 3e-4 * inf;
            assert!((a - f).abs() <= tol, "{name}[{i}]: analytic {a} fd {f}");
            num += (a - f).powi(2);
            den += a * a;
        }
        let rel = (num / den).sqrt();
        assert!(rel < 1e-3, "{name}: relative error {rel:e}");
    }
}

/// Dual-clip bounds the per-sample loss by −c·Â: with A < 0 and a huge ratio, the loss equals
/// −c·Â and its gradient vanishes; without dual-clip it grows with the ratio.
#[test]
fn dual_clip_bounds_negative_advantage_loss() {
    let mut c = make_case();
    c.cfg.ent_coef = 0.0;
    c.cfg.vf_coef = 0.0;
    c.cfg.norm_adv = false;
    let (one_obs, one_act) = (c.obs[..OBS].to_vec(), c.actions[..ACT].to_vec());
    let mut w = MlpWork::default();
    let mu = c.ac.policy_mean(&one_obs, 1, &mut w).unwrap().to_vec();
    let logp = dist::log_prob(&one_act, &mu, &c.ac.log_std);
    let big = PpoBatch {
        obs: &one_obs,
        actions: &one_act,
        behavior_logp: &[logp - 3.0], // ratio = e³ ≈ 20
        advantages: &[-2.0],
        returns: &[0.0],
        old_values: &[0.0],
    };
    let mut g = c.ac.zero_grads();
    let t = loss_and_grad(&c.ac, &big, &c.cfg, &mut PpoWork::default(), &mut g).unwrap();
    assert!((t.policy_loss - 6.0).abs() < 1e-6, "loss = −c·A = 6, got {}", t.policy_loss);
    assert!(g.policy.iter().all(|&x| x == 0.0) && g.log_std.iter().all(|&x| x == 0.0));
    c.cfg.dual_clip = None;
    let t = loss_and_grad(&c.ac, &big, &c.cfg, &mut PpoWork::default(), &mut g).unwrap();
    assert!(t.policy_loss > 30.0, "unbounded without dual-clip: {}", t.policy_loss);
}

// ---------------------------------------------------------------------------------------------
// Golden case for the independent numpy reference.

fn layers_json(m: &Mlp, flat: &[f32]) -> serde_json::Value {
    let named = m.named("x", flat);
    let v: Vec<serde_json::Value> = named
        .chunks(2)
        .zip(m.layers())
        .map(|(wb, l)| {
            serde_json::json!({
                "in_dim": l.in_dim, "out_dim": l.out_dim, "activation": l.activation.name(),
                "weight": wb[0].2, "bias": wb[1].2,
            })
        })
        .collect();
    serde_json::Value::Array(v)
}

fn golden_json() -> serde_json::Value {
    let c = make_case();
    let mut g = c.ac.zero_grads();
    let t = loss_and_grad(&c.ac, &c.batch(), &c.cfg, &mut PpoWork::default(), &mut g).unwrap();
    let [unclipped, clipped, dual, vclip] = regions(&c);
    serde_json::json!({
        "about": "PPO loss case written by valex-learner (learner/src/method/ppo/tests.rs); checked by tests/test_ppo_reference.py. Regenerate: VALEX_REGEN_GOLDEN=1 cargo test --release -p valex-learner --lib method::ppo::tests::golden",
        "config": {
            "clip_coef": c.cfg.clip_coef, "dual_clip": c.cfg.dual_clip, "clip_vloss": c.cfg.clip_vloss,
            "norm_adv": c.cfg.norm_adv, "ent_coef": c.cfg.ent_coef, "vf_coef": c.cfg.vf_coef,
        },
        "n": N, "obs_dim": OBS, "act_dim": ACT,
        "regions": {"unclipped": unclipped, "clipped": clipped, "dual_clipped": dual, "value_clipped": vclip},
        "params": {
            "policy": layers_json(&c.ac.policy, c.ac.policy.params()),
            "log_std": c.ac.log_std,
            "value": layers_json(&c.ac.value, c.ac.value.params()),
        },
        "inputs": {
            "obs": c.obs, "actions": c.actions, "behavior_logp": c.blogp,
            "advantages": c.adv, "returns": c.ret, "old_values": c.oldv,
        },
        "expected": {
            "policy_loss": t.policy_loss, "value_loss": t.value_loss, "entropy": t.entropy,
            "loss": t.loss, "approx_kl": t.approx_kl, "clip_frac": t.clip_frac,
            "grads": {
                "policy": layers_json(&c.ac.policy, &g.policy),
                "log_std": g.log_std,
                "value": layers_json(&c.ac.value, &g.value),
            },
        },
    })
}

#[test]
fn golden_case_is_current() {
    crate::method::golden::check_or_regenerate("ppo_case.json", &golden_json());
}

// ---------------------------------------------------------------------------------------------

#[test]
fn safetensors_round_trip_with_optimizer_state() {
    let c = make_case();
    let mut l =
        PpoLearner::from_model(c.ac.clone(), PpoConfig { update_epochs: 1, num_minibatches: 4, ..c.cfg.clone() }, 1);
    l.update(&c.batch()).unwrap();
    let bytes = l.to_safetensors().unwrap();
    let mut fresh = PpoLearner::from_model(c.ac.clone(), l.cfg.clone(), 1);
    fresh.load_safetensors(&bytes).unwrap();
    assert_eq!(fresh.ac, l.ac);
    assert_eq!(fresh.opt.moments, l.opt.moments);
    assert_eq!(fresh.opt.adam.t, 4);
    // With the shuffle RNG carried separately (it belongs to the checkpoint's JSON state),
    // continuing from the restored state is bit-identical to continuing from the original.
    let saved = l.shuffle_rng();
    let mut rng = ChaCha8Rng::from_seed(saved.get_seed());
    rng.set_stream(saved.get_stream());
    rng.set_word_pos(saved.get_word_pos());
    fresh.set_shuffle_rng(rng);
    l.update(&c.batch()).unwrap();
    fresh.update(&c.batch()).unwrap();
    assert_eq!(fresh.ac, l.ac);
    assert_eq!(fresh.opt.moments, l.opt.moments);

    let policy_only = c.ac.to_safetensors().unwrap();
    assert_eq!(ActorCritic::from_safetensors(&policy_only).unwrap(), c.ac);
    assert!(ActorCritic::from_safetensors(&policy_only[..policy_only.len() / 2]).is_err());
    // Metadata claiming a huge model is rejected before anything that size is allocated.
    let (map, mut meta) = crate::nn::load_tensors(&policy_only).unwrap();
    meta.insert("hidden".into(), "[100000000000, 8]".into());
    let t: Vec<(String, Vec<usize>, &[f32])> =
        map.iter().map(|(k, v)| (k.clone(), v.shape.clone(), &v.data[..])).collect();
    let forged = crate::nn::save_tensors(&t, meta).unwrap();
    assert!(matches!(ActorCritic::from_safetensors(&forged), Err(PpoError::Io(_))));
    let other = PpoLearner::new(5, 2, PpoConfig::default(), 0).unwrap();
    assert!(fresh.clone().load_safetensors(&other.to_safetensors().unwrap()).is_err(), "shape mismatch");
}

#[test]
fn config_defaults_are_cleanrl_and_unknown_keys_are_rejected() {
    let c: PpoConfig = serde_json::from_str("{}").unwrap();
    assert_eq!(c, PpoConfig::default());
    assert_eq!((c.learning_rate, c.update_epochs, c.num_minibatches, c.clip_coef), (3e-4, 10, 32, 0.2));
    assert_eq!((c.vf_coef, c.ent_coef, c.max_grad_norm, c.gamma, c.gae_lambda), (0.5, 0.0, 0.5, 0.99, 0.95));
    assert_eq!((c.clip_vloss, c.norm_adv, c.dual_clip, c.adam_eps), (true, true, Some(3.0), 1e-5));
    let c: PpoConfig = serde_json::from_str(r#"{"dual_clip": null, "target_kl": 0.02}"#).unwrap();
    assert_eq!((c.dual_clip, c.target_kl), (None, Some(0.02)));
    assert!(serde_json::from_str::<PpoConfig>(r#"{"clip": 0.1}"#).is_err());
}

#[test]
fn cleanrl_init_gains() {
    let ac = ActorCritic::new(17, 6, &[64, 64], 3).unwrap();
    let head = ac.policy.layer(2).unwrap();
    // Orthogonal rows of norm = gain (rows ≤ cols).
    for r in head.weight.chunks(64) {
        let n = r.iter().map(|x| x * x).sum::<f32>().sqrt();
        assert!((n - 0.01).abs() < 1e-5, "{n}");
    }
    let vhead = ac.value.layer(2).unwrap();
    let n = vhead.weight.iter().map(|x| x * x).sum::<f32>().sqrt();
    assert!((n - 1.0).abs() < 1e-5);
    let h0 = ac.policy.layer(0).unwrap();
    // Tall 64×17: columns of norm √2.
    let col0 = (0..64).map(|r| h0.weight[r * 17].powi(2)).sum::<f32>().sqrt();
    assert!((col0 - 2f32.sqrt()).abs() < 1e-5);
    assert!(ac.policy.layers().chain(ac.value.layers()).all(|l| l.bias.iter().all(|&b| b == 0.0)));
    assert_eq!(ac.log_std, vec![0.0; 6]);
}

#[test]
fn bad_batches_are_errors_not_panics() {
    let c = make_case();
    let mut l = PpoLearner::from_model(c.ac.clone(), c.cfg.clone(), 0);
    let mut b = c.batch();
    b.returns = &c.ret[..3];
    assert!(matches!(l.update(&b), Err(PpoError::Shape { what: "returns", .. })));
    let nan = vec![f32::NAN; N];
    let mut b = c.batch();
    b.advantages = &nan;
    assert!(matches!(l.update(&b), Err(PpoError::NonFinite("advantages"))));
    let e: [f32; 0] = [];
    let empty = PpoBatch { obs: &e, actions: &e, behavior_logp: &e, advantages: &e, returns: &e, old_values: &e };
    assert!(matches!(l.update(&empty), Err(PpoError::Empty)));
    assert_eq!(l.ac, c.ac, "a rejected batch changes nothing");
}

#[test]
fn target_kl_stops_early_and_stats_are_sane() {
    let c = make_case();
    let cfg = PpoConfig { target_kl: Some(0.0), num_minibatches: 4, ..c.cfg.clone() };
    let mut l = PpoLearner::from_model(c.ac.clone(), cfg, 0);
    let s = l.update(&c.batch()).unwrap();
    assert_eq!((s.epochs, s.minibatches), (1, 4), "{s:?}");
    assert!(s.approx_kl >= 0.0 && (0.0..=1.0).contains(&s.clip_frac) && s.grad_norm > 0.0);
    let ev = explained_variance(&c.oldv, &c.ret);
    assert_eq!(s.explained_variance, ev);
    assert!((explained_variance(&[1.0, 2.0, 3.0], &[1.0, 2.0, 3.0]) - 1.0).abs() < 1e-12);
    assert!(explained_variance(&[0.0; 3], &[1.0; 3]).is_nan());
}

// ---------------------------------------------------------------------------------------------
// Learning test: 1-D target reaching. obs = (x, g) with x, g ~ U(−1, 1); action a moves
// x ← clip(x + 0.2·clip(a, −1, 1), −1.5, 1.5); reward −|x − g|; episodes are truncated after
// 20 steps (so the truncation bootstrap path is exercised). Doing nothing scores ≈ −13.

const EP_LEN: usize = 20;

struct Reach {
    x: Vec<f32>,
    g: Vec<f32>,
    t: Vec<usize>,
}

impl Reach {
    fn new(k: usize, rng: &mut ChaCha8Rng) -> Self {
        let mut e = Reach { x: vec![0.0; k], g: vec![0.0; k], t: vec![0; k] };
        (0..k).for_each(|i| e.reset(i, rng));
        e
    }
    fn reset(&mut self, i: usize, rng: &mut ChaCha8Rng) {
        let u = Uniform::new(-1.0f32, 1.0).unwrap();
        (self.x[i], self.g[i], self.t[i]) = (u.sample(rng), u.sample(rng), 0);
    }
    fn obs(&self, i: usize) -> [f32; 2] {
        [self.x[i], self.g[i]]
    }
    /// Returns (reward, truncated, final obs).
    fn step(&mut self, i: usize, a: f32) -> (f32, bool, [f32; 2]) {
        self.x[i] = (self.x[i] + 0.2 * a.clamp(-1.0, 1.0)).clamp(-1.5, 1.5);
        self.t[i] += 1;
        (-(self.x[i] - self.g[i]).abs(), self.t[i] == EP_LEN, self.obs(i))
    }
}

/// Mean return of the deterministic policy (a = μ) over 200 fixed episodes.
fn evaluate(ac: &ActorCritic) -> f32 {
    let mut rng = ChaCha8Rng::seed_from_u64(999);
    let k = 200;
    let mut env = Reach::new(k, &mut rng);
    let mut w = MlpWork::default();
    let mut total = 0.0;
    for _ in 0..EP_LEN {
        let obs: Vec<f32> = (0..k).flat_map(|i| env.obs(i)).collect();
        let mu = ac.policy_mean(&obs, k, &mut w).unwrap().to_vec();
        for i in 0..k {
            total += env.step(i, mu[i]).0;
        }
    }
    total / k as f32
}

#[test]
fn ppo_learns_target_reaching() {
    let (k, t_len, iters) = (16, 64, 30);
    let cfg = PpoConfig { num_minibatches: 16, ..PpoConfig::default() };
    let mut l = PpoLearner::new(2, 1, cfg.clone(), 5).unwrap();
    let untrained = evaluate(&l.ac);
    let mut rng = ChaCha8Rng::seed_from_u64(6);
    let mut env = Reach::new(k, &mut rng);
    let mut w = MlpWork::default();
    let n = t_len * k;
    let start = std::time::Instant::now();
    for it in 0..iters {
        l.set_lr(cfg.learning_rate * (1.0 - it as f32 / iters as f32));
        let (mut obs, mut act, mut logp) = (Vec::with_capacity(n * 2), vec![0.0; n], vec![0.0; n]);
        let (mut rew, mut trunc, mut next_obs) = (vec![0.0; n], vec![0u8; n], Vec::with_capacity(n * 2));
        for t in 0..t_len {
            let o: Vec<f32> = (0..k).flat_map(|i| env.obs(i)).collect();
            l.ac.sample(&o, k, &mut rng, &mut w, &mut act[t * k..(t + 1) * k], &mut logp[t * k..(t + 1) * k]).unwrap();
            for i in 0..k {
                let (r, tr, fin) = env.step(i, act[t * k + i]);
                rew[t * k + i] = r;
                trunc[t * k + i] = tr as u8;
                next_obs.extend_from_slice(&fin);
                if tr {
                    env.reset(i, &mut rng);
                }
            }
            obs.extend_from_slice(&o);
        }
        let values = l.values(&obs, n).unwrap();
        let next_values = l.values(&next_obs, n).unwrap();
        let term = vec![0u8; n];
        let (adv, ret) = gae(&rew, &values, &next_values, &term, &trunc, t_len, k, cfg.gamma, cfg.gae_lambda).unwrap();
        let batch = PpoBatch {
            obs: &obs,
            actions: &act,
            behavior_logp: &logp,
            advantages: &adv,
            returns: &ret,
            old_values: &values,
        };
        l.update(&batch).unwrap();
    }
    let trained = evaluate(&l.ac);
    eprintln!("reach: untrained {untrained:.2}, trained {trained:.2}, {:.2?}", start.elapsed());
    assert!(untrained < -10.0, "untrained baseline {untrained}");
    assert!(trained > -4.0, "PPO did not learn: {untrained} → {trained}");
}

/// A behaviour log-prob of ∓1e30 passes the decoder (it is finite) and made r = exp(logπ ± 1e30)
/// = ∞ or 0. Before, the clipped branch's d ℓ/d r = 0 times r gave NaN gradients (0·∞), Adam then
/// wrote NaN into every parameter, and approx-KL was ∞. Now log r is clamped to ±LOG_RATIO_MAX:
/// the sample carries no gradient and every figure is finite.
#[test]
fn a_behaviour_log_prob_of_minus_1e30_gives_finite_gradients() {
    let mut work = PpoWork::default();
    let mut grads = make_case().ac.zero_grads();
    for (i, adv, blogp) in [(0usize, 1.0f32, -1e30f32), (1, -1.0, -1e30), (0, 1.0, 1e30), (1, -1.0, 1e30)] {
        // Â > 0: the clip's flat branch; Â < 0: the dual clip's.
        let mut bad = make_case();
        bad.adv[i] = adv * 100.0;
        bad.blogp[i] = blogp;
        let t = loss_and_grad(&bad.ac, &bad.batch(), &bad.cfg, &mut work, &mut grads).unwrap();
        for g in [&grads.policy, &grads.log_std, &grads.value] {
            assert!(g.iter().all(|x| x.is_finite()), "Â = {adv}: non-finite gradient");
        }
        assert!(t.policy_loss.is_finite() && t.approx_kl.is_finite(), "the loss and approx-KL are finite");
        let mut learner = PpoLearner::from_model(bad.ac.clone(), bad.cfg.clone(), 3);
        learner.update(&bad.batch()).unwrap();
        let params = [learner.ac.policy.params(), &learner.ac.log_std[..], learner.ac.value.params()];
        assert!(params.iter().all(|p| p.iter().all(|x| x.is_finite())), "Â = {adv}: Adam wrote a NaN");
    }
}
