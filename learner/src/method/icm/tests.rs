//! ICM tests: finite-difference check of the whole loss with and without the stop-gradient on
//! the forward target, novelty (transitions unlike the training data earn more reward), and the
//! safetensors round trip with optimiser state.

use super::*;
use rand::Rng;
use rand_distr::StandardNormal;

const OBS: usize = 3;
const ACT: usize = 2;

fn cfg(target_grad: bool) -> IcmConfig {
    IcmConfig {
        feature_dim: 4,
        encoder_hidden: vec![6],
        model_hidden: vec![5],
        forward_target_grad: target_grad,
        ..IcmConfig::default()
    }
}

/// Point-mass dynamics s' = s + 0.1·[a, a₀ − a₁]: what an ICM can learn to predict.
fn transitions(n: usize, centre: f32, rng: &mut ChaCha8Rng) -> (Vec<f32>, Vec<f32>, Vec<f32>) {
    let mut obs = Vec::with_capacity(n * OBS);
    let mut next = Vec::with_capacity(n * OBS);
    let mut act = Vec::with_capacity(n * ACT);
    for _ in 0..n {
        let s: [f32; OBS] = std::array::from_fn(|_| centre + 0.5 * rng.sample::<f32, _>(StandardNormal));
        let a: [f32; ACT] = std::array::from_fn(|_| rng.random_range(-1.0f32..1.0));
        let d = [a[0], a[1], a[0] - a[1]];
        obs.extend_from_slice(&s);
        next.extend((0..OBS).map(|j| s[j] + 0.1 * d[j]));
        act.extend_from_slice(&a);
    }
    (obs, next, act)
}

fn loss_of(m: &IcmModel, b: &IcmBatch<'_>, c: &IcmConfig) -> f64 {
    loss_and_grad(m, b, c, &mut IcmWork::default(), &mut m.zero_grads()).unwrap().loss
}

/// Central differences (h = 2e-3) on every parameter of the three networks; the same criterion
/// as the PPO check. With the stop-gradient the loss as a function of θ still sees φ' move, so
/// the check compares against a loss whose target is frozen at the current encoder.
#[test]
fn gradcheck_icm_loss_both_target_settings() {
    let mut rng = ChaCha8Rng::seed_from_u64(7);
    let (obs, next, act) = transitions(12, 0.0, &mut rng);
    let b = IcmBatch { obs: &obs, next_obs: &next, actions: &act };
    for target_grad in [true, false] {
        let c = cfg(target_grad);
        let m = IcmModel::new(OBS, ACT, &c, 3).unwrap();
        let mut g = m.zero_grads();
        loss_and_grad(&m, &b, &c, &mut IcmWork::default(), &mut g).unwrap();
        // Frozen target: the forward loss against φ' of the unperturbed encoder.
        let mut w = IcmWork::default();
        m.run(&b, 12, &mut w).unwrap();
        let frozen: Vec<f32> = w.enc.output()[12 * 4..].to_vec();
        let loss = |m: &IcmModel| -> f64 {
            if target_grad {
                return loss_of(m, &b, &c);
            }
            let mut w = IcmWork::default();
            m.run(&b, 12, &mut w).unwrap();
            let lf: f64 =
                w.fwd.output().iter().zip(&frozen).map(|(p, t)| 0.5 * ((p - t) * (p - t)) as f64).sum::<f64>() / 12.0;
            let li: f64 = w.inv.output().iter().zip(&act).map(|(p, t)| ((p - t) * (p - t)) as f64).sum::<f64>()
                / (12 * ACT) as f64;
            (1.0 - c.beta as f64) * li + c.beta as f64 * lf
        };
        let h = 2e-3f32;
        for (which, name, an) in [(0, "encoder", &g.encoder), (1, "forward", &g.forward), (2, "inverse", &g.inverse)] {
            let inf = an.iter().fold(0.0f64, |x, &v| x.max((v as f64).abs()));
            assert!(inf > 1e-4, "{name}: gradient must not vanish in the test case");
            let (mut num, mut den) = (0.0, 0.0);
            for (i, &a) in an.iter().enumerate() {
                let mut ms = [m.clone(), m.clone()];
                for (mm, s) in ms.iter_mut().zip([h, -h]) {
                    [&mut mm.encoder, &mut mm.forward, &mut mm.inverse][which].params_mut()[i] += s;
                }
                let fd = (loss(&ms[0]) - loss(&ms[1])) / (2.0 * h as f64);
                let a = a as f64;
                let tol = 2e-3 * a.abs().max(fd.abs()) + 3e-4 * inf;
                assert!((a - fd).abs() <= tol, "{name}[{i}] target_grad={target_grad}: analytic {a} fd {fd}");
                num += (a - fd).powi(2);
                den += a * a;
            }
            let rel = (num / den).sqrt();
            assert!(rel < 2e-3, "{name} target_grad={target_grad}: relative error {rel:e}");
        }
    }
}

/// With the stop-gradient the encoder gets no gradient from the forward loss through φ', so the
/// two settings must differ in exactly the encoder's gradient.
#[test]
fn stop_gradient_changes_only_the_encoder_gradient() {
    let mut rng = ChaCha8Rng::seed_from_u64(8);
    let (obs, next, act) = transitions(16, 0.0, &mut rng);
    let b = IcmBatch { obs: &obs, next_obs: &next, actions: &act };
    let m = IcmModel::new(OBS, ACT, &cfg(false), 4).unwrap();
    let (mut g0, mut g1) = (m.zero_grads(), m.zero_grads());
    let l0 = loss_and_grad(&m, &b, &cfg(false), &mut IcmWork::default(), &mut g0).unwrap();
    let l1 = loss_and_grad(&m, &b, &cfg(true), &mut IcmWork::default(), &mut g1).unwrap();
    assert_eq!(l0, l1, "the loss value does not depend on the switch");
    assert_eq!((g0.forward, g0.inverse), (g1.forward, g1.inverse));
    assert_ne!(g0.encoder, g1.encoder);
}

/// Trained on one region of the state space, the ICM predicts transitions there better than in
/// a region it never saw: novel transitions earn a higher intrinsic reward.
#[test]
fn novel_transitions_earn_more_reward_than_familiar_ones() {
    let mut rng = ChaCha8Rng::seed_from_u64(9);
    let mut icm = Icm::new(OBS, ACT, IcmConfig { epochs: 1, minibatch_size: 64, ..IcmConfig::default() }, 5).unwrap();
    let (o, n, a) = transitions(256, -1.0, &mut rng);
    let before = icm.rewards(&IcmBatch { obs: &o, next_obs: &n, actions: &a }).unwrap();
    let mut first = None;
    for _ in 0..150 {
        let (o, n, a) = transitions(256, -1.0, &mut rng);
        let s = icm.train(&IcmBatch { obs: &o, next_obs: &n, actions: &a }).unwrap();
        first.get_or_insert(s);
    }
    let mean = |v: &[f32]| v.iter().map(|&x| x as f64).sum::<f64>() / v.len() as f64;
    let (o, n, a) = transitions(256, -1.0, &mut rng);
    let familiar = mean(&icm.rewards(&IcmBatch { obs: &o, next_obs: &n, actions: &a }).unwrap());
    let (o, n, a) = transitions(256, 2.5, &mut rng);
    let novel = mean(&icm.rewards(&IcmBatch { obs: &o, next_obs: &n, actions: &a }).unwrap());
    let (o, n, a) = transitions(256, -1.0, &mut rng);
    let last = icm.train(&IcmBatch { obs: &o, next_obs: &n, actions: &a }).unwrap();
    let first = first.unwrap();
    assert!(
        last.forward_loss < 0.5 * first.forward_loss && last.inverse_loss < first.inverse_loss,
        "{first:?} -> {last:?}"
    );
    assert!(familiar < 0.5 * mean(&before), "training lowers the familiar reward: {} -> {familiar}", mean(&before));
    assert!(novel > 3.0 * familiar, "novel {novel} vs familiar {familiar}");
}

#[test]
fn safetensors_round_trip_restores_parameters_and_optimiser() {
    let mut rng = ChaCha8Rng::seed_from_u64(10);
    let mut icm = Icm::new(OBS, ACT, cfg(false), 6).unwrap();
    let (o, n, a) = transitions(64, 0.0, &mut rng);
    let b = IcmBatch { obs: &o, next_obs: &n, actions: &a };
    icm.train(&b).unwrap();
    let bytes = icm.to_safetensors().unwrap();
    let mut other = Icm::new(OBS, ACT, cfg(false), 99).unwrap();
    other.load_safetensors(&bytes).unwrap();
    other.set_shuffle_rng(icm.shuffle_rng().clone());
    assert_eq!(other.model, icm.model);
    // The same next step from both: identical only if the Adam moments and step count came back.
    let (s1, s2) = (icm.train(&b).unwrap(), other.train(&b).unwrap());
    assert_eq!(s1, s2);
    assert_eq!(other.model, icm.model);
    // A file of another architecture is refused and leaves the model untouched.
    let mut small = Icm::new(OBS, ACT, IcmConfig { feature_dim: 3, ..cfg(false) }, 1).unwrap();
    let kept = small.model.clone();
    assert!(small.load_safetensors(&bytes).is_err());
    assert_eq!(small.model, kept);
}

#[test]
fn bad_batches_are_errors() {
    let mut icm = Icm::new(OBS, ACT, cfg(false), 1).unwrap();
    let ok = vec![0.0f32; 2 * OBS];
    assert!(icm.train(&IcmBatch { obs: &ok, next_obs: &ok[..OBS], actions: &[0.0; 2 * ACT] }).is_err());
    assert!(icm.train(&IcmBatch { obs: &ok, next_obs: &ok, actions: &[f32::NAN; 2 * ACT] }).is_err());
    assert!(icm.rewards(&IcmBatch { obs: &[], next_obs: &[], actions: &[] }).is_err());
}
