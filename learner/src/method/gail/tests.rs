//! Discriminator tests: finite-difference check of L_D, the classifier separating expert from
//! random pairs on a small set (and its reward following), the safetensors round trip with the
//! optimiser state, and bad batches.
#![allow(clippy::needless_range_loop)] // finite differences index several arrays by one parameter

use super::*;
use rand_distr::StandardNormal;

const OBS: usize = 3;
const ACT: usize = 2;

fn random_pairs(n: usize, rng: &mut ChaCha8Rng) -> (Vec<f32>, Vec<f32>) {
    let obs = (0..n * OBS).map(|_| rng.sample::<f32, _>(StandardNormal)).collect();
    let act = (0..n * ACT).map(|_| rng.random_range(-1.0f32..1.0)).collect();
    (obs, act)
}

/// An "expert" whose action is a fixed function of the state: what a discriminator on (s, a)
/// must learn to recognise.
fn expert_pairs(n: usize, rng: &mut ChaCha8Rng) -> (Vec<f32>, Vec<f32>) {
    let (obs, _) = random_pairs(n, rng);
    let act = obs.chunks(OBS).flat_map(|s| [(0.8 * s[0]).tanh(), (s[1] - s[2]).tanh() * 0.5]).collect();
    (obs, act)
}

fn loss(d: &Discriminator, ag: &Pairs<'_>, ex: &Pairs<'_>) -> f64 {
    let mut g = vec![0.0; d.net.num_params()];
    loss_and_grad(d, ag, ex, &mut DiscWork::default(), &mut g).unwrap().loss
}

#[test]
fn gradcheck_discriminator_loss() {
    let mut rng = ChaCha8Rng::seed_from_u64(11);
    let (ao, aa) = random_pairs(9, &mut rng);
    let (eo, ea) = expert_pairs(7, &mut rng);
    let (ag, ex) = (Pairs { obs: &ao, actions: &aa }, Pairs { obs: &eo, actions: &ea });
    let mut d = Discriminator::new(OBS, ACT, &[6, 5], 3).unwrap();
    // Away from the initialisation, so the logits are not all near 0.
    for p in d.net.params_mut() {
        *p += rng.random_range(-0.5f32..0.5);
    }
    let mut g = vec![0.0; d.net.num_params()];
    loss_and_grad(&d, &ag, &ex, &mut DiscWork::default(), &mut g).unwrap();
    let h = 2e-3f32;
    let mut worst = 0f64;
    for i in 0..d.net.num_params() {
        let keep = d.net.params()[i];
        d.net.params_mut()[i] = keep + h;
        let up = loss(&d, &ag, &ex);
        d.net.params_mut()[i] = keep - h;
        let down = loss(&d, &ag, &ex);
        d.net.params_mut()[i] = keep;
        let num = (up - down) / (2.0 * h as f64);
        let err = (num - g[i] as f64).abs() / (1e-3 + num.abs().max(g[i].abs() as f64));
        worst = worst.max(err);
    }
    assert!(worst < 2e-2, "worst relative gradient error {worst}");
}

#[test]
fn discriminator_tells_expert_from_random_and_rewards_the_expert() {
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    let (eo, ea) = expert_pairs(512, &mut rng);
    let cfg = GailConfig { epochs: 4, minibatch_size: 64, learning_rate: 1e-3, ..GailConfig::default() };
    let mut gail = Gail::new(OBS, ACT, cfg, 1).unwrap();
    let identity = |raw: &[f32], out: &mut [f32]| -> anyhow::Result<()> {
        out.copy_from_slice(raw);
        Ok(())
    };
    let mut last = GailStats::default();
    for _ in 0..40 {
        let (ao, aa) = random_pairs(512, &mut rng);
        last = gail.train(&Pairs { obs: &ao, actions: &aa }, &eo, &ea, &identity).unwrap();
    }
    assert!(last.expert_accuracy > 0.9 && last.agent_accuracy > 0.9, "{last:?}");
    // Held-out pairs of both kinds: the reward −log(1 − D) is far higher on the expert's.
    let (to, ta) = expert_pairs(256, &mut rng);
    let (ro, ra) = random_pairs(256, &mut rng);
    let mean = |v: Vec<f32>| v.iter().sum::<f32>() / v.len() as f32;
    let r_expert = mean(gail.rewards(&Pairs { obs: &to, actions: &ta }).unwrap());
    let r_random = mean(gail.rewards(&Pairs { obs: &ro, actions: &ra }).unwrap());
    assert!(r_expert > 3.0 * r_random, "expert reward {r_expert}, random {r_random}");
    let p = gail.disc.probabilities(&Pairs { obs: &to, actions: &ta }, &mut DiscWork::default()).unwrap();
    assert!(mean(p) > 0.8);
    // The logit form: positive on the expert's pairs, negative on random ones, and softplus of
    // it is the positive form.
    let mut w = DiscWork::default();
    let z_expert = gail.disc.rewards(&Pairs { obs: &to, actions: &ta }, RewardForm::Logit, &mut w).unwrap();
    let z_random = gail.disc.rewards(&Pairs { obs: &ro, actions: &ra }, RewardForm::Logit, &mut w).unwrap();
    assert!(mean(z_expert.clone()) > 0.0 && mean(z_random) < 0.0);
    let pos = gail.disc.rewards(&Pairs { obs: &to, actions: &ta }, RewardForm::Positive, &mut w).unwrap();
    assert!(z_expert.iter().zip(&pos).all(|(&z, &p)| (softplus(z) - p).abs() < 1e-6));
}

#[test]
fn safetensors_round_trip_keeps_parameters_and_adam_state() {
    let mut rng = ChaCha8Rng::seed_from_u64(2);
    let (eo, ea) = expert_pairs(64, &mut rng);
    let (ao, aa) = random_pairs(64, &mut rng);
    let ident = |raw: &[f32], out: &mut [f32]| -> anyhow::Result<()> {
        out.copy_from_slice(raw);
        Ok(())
    };
    let cfg = GailConfig { minibatch_size: 16, ..GailConfig::default() };
    let mut a = Gail::new(OBS, ACT, cfg.clone(), 1).unwrap();
    a.train(&Pairs { obs: &ao, actions: &aa }, &eo, &ea, &ident).unwrap();
    let mut b = Gail::new(OBS, ACT, cfg, 99).unwrap();
    b.load_safetensors(&a.to_safetensors().unwrap()).unwrap();
    b.set_rng(a.rng().clone());
    assert_eq!(a.disc, b.disc);
    let sa = a.train(&Pairs { obs: &ao, actions: &aa }, &eo, &ea, &ident).unwrap();
    let sb = b.train(&Pairs { obs: &ao, actions: &aa }, &eo, &ea, &ident).unwrap();
    assert_eq!(sa, sb);
    assert_eq!(a.disc, b.disc);
    // Another architecture is refused and leaves the target untouched.
    let mut c = Gail::new(OBS, ACT, GailConfig { hidden: vec![8], ..GailConfig::default() }, 1).unwrap();
    let before = c.disc.clone();
    assert!(c.load_safetensors(&a.to_safetensors().unwrap()).is_err());
    assert_eq!(c.disc, before);
}

#[test]
fn bad_batches_are_errors_and_softplus_never_overflows() {
    let d = Discriminator::new(OBS, ACT, &[4], 0).unwrap();
    let mut w = DiscWork::default();
    let obs = vec![0.0; 2 * OBS];
    assert!(matches!(
        d.rewards(&Pairs { obs: &obs, actions: &[0.0; 3] }, RewardForm::Positive, &mut w),
        Err(GailError::Shape { .. })
    ));
    assert!(matches!(
        d.rewards(&Pairs { obs: &obs, actions: &[0.0, f32::NAN, 0.0, 0.0] }, RewardForm::Logit, &mut w),
        Err(GailError::NonFinite("actions"))
    ));
    let mut g = vec![0.0; d.net.num_params()];
    let ok = Pairs { obs: &obs, actions: &[0.0; 4] };
    let none = Pairs { obs: &[], actions: &[] };
    assert!(matches!(loss_and_grad(&d, &ok, &none, &mut w, &mut g), Err(GailError::NoExpert)));
    for z in [-1e4f32, -50.0, 0.0, 50.0, 1e4] {
        let s = softplus(z);
        assert!(s.is_finite() && s >= 0.0 && (s - z.max(0.0)).abs() < 0.7, "softplus({z}) = {s}");
        assert!((sigmoid(z) + sigmoid(-z) - 1.0).abs() < 1e-6);
    }
}
