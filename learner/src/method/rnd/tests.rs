//! RND tests: finite-difference check of the masked predictor loss, the target never moving,
//! novelty (states unlike the training data earn more reward), the update proportion, and the
//! safetensors round trip with optimiser state.

use super::*;
use rand_distr::StandardNormal;

const OBS: usize = 3;

fn cfg() -> RndConfig {
    RndConfig { feature_dim: 4, target_hidden: vec![5], predictor_hidden: vec![6, 5], ..RndConfig::default() }
}

fn states(n: usize, centre: f32, rng: &mut ChaCha8Rng) -> Vec<f32> {
    (0..n * OBS).map(|_| centre + 0.5 * rng.sample::<f32, _>(StandardNormal)).collect()
}

/// Central differences on every predictor parameter, rows masked in and out; inputs past the
/// clip check that the clipped values are what both networks see.
#[test]
fn gradcheck_masked_predictor_loss() {
    let mut rng = ChaCha8Rng::seed_from_u64(7);
    let mut x = states(10, 0.0, &mut rng);
    x[0] = 9.0;
    let mask: Vec<bool> = (0..10).map(|i| i % 3 != 1).collect();
    let m = RndModel::new(OBS, &cfg(), 3).unwrap();
    let mut g = vec![0.0; m.predictor.num_params()];
    let clip = cfg().obs_clip;
    loss_and_grad(&m, &x, &mask, clip, &mut RndWork::default(), &mut g).unwrap();
    let loss = |m: &RndModel| {
        let mut w = RndWork::default();
        loss_and_grad(m, &x, &mask, clip, &mut w, &mut vec![0.0; m.predictor.num_params()]).unwrap()
    };
    let inf = g.iter().fold(0.0f64, |a, &v| a.max((v as f64).abs()));
    assert!(inf > 1e-4, "the gradient must not vanish in the test case");
    let h = 2e-3f32;
    let (mut num, mut den) = (0.0, 0.0);
    for (i, &a) in g.iter().enumerate() {
        let mut ms = [m.clone(), m.clone()];
        for (mm, s) in ms.iter_mut().zip([h, -h]) {
            mm.predictor.params_mut()[i] += s;
        }
        let fd = (loss(&ms[0]) - loss(&ms[1])) / (2.0 * h as f64);
        let a = a as f64;
        assert!((a - fd).abs() <= 2e-3 * a.abs().max(fd.abs()) + 3e-4 * inf, "predictor[{i}]: analytic {a} fd {fd}");
        num += (a - fd).powi(2);
        den += a * a;
    }
    assert!((num / den).sqrt() < 2e-3, "relative error {:e}", (num / den).sqrt());
    // A mask that selects nothing: zero loss and zero gradient.
    loss_and_grad(&m, &x, &[false; 10], clip, &mut RndWork::default(), &mut g).unwrap();
    assert!(g.iter().all(|&v| v == 0.0));
}

/// Trained on one region, the predictor matches the target there and not elsewhere: novel
/// states earn more reward, and the target network never changes.
#[test]
fn novel_states_earn_more_reward_and_the_target_stays_fixed() {
    let mut rng = ChaCha8Rng::seed_from_u64(9);
    let mut rnd = Rnd::new(OBS, RndConfig { learning_rate: 1e-3, ..cfg() }, 5).unwrap();
    let target = rnd.model.target.clone();
    let mean = |v: &[f32]| v.iter().map(|&x| x as f64).sum::<f64>() / v.len() as f64;
    let before = mean(&rnd.rewards(&states(256, -1.0, &mut rng)).unwrap());
    for _ in 0..150 {
        rnd.train(&states(256, -1.0, &mut rng)).unwrap();
    }
    let familiar = mean(&rnd.rewards(&states(256, -1.0, &mut rng)).unwrap());
    let novel = mean(&rnd.rewards(&states(256, 2.5, &mut rng)).unwrap());
    assert_eq!(rnd.model.target, target);
    assert!(familiar < 0.2 * before, "training lowers the familiar reward: {before} -> {familiar}");
    assert!(novel > 3.0 * familiar, "novel {novel} vs familiar {familiar}");
}

#[test]
fn the_predictor_trains_on_about_update_proportion_of_the_rows() {
    let mut rng = ChaCha8Rng::seed_from_u64(11);
    for p in [0.25f32, 1.0] {
        let mut rnd = Rnd::new(OBS, RndConfig { update_proportion: p, ..cfg() }, 2).unwrap();
        let s = rnd.train(&states(2048, 0.0, &mut rng)).unwrap();
        assert!((s.trained_share - p as f64).abs() < 0.03, "p = {p}: trained on {}", s.trained_share);
        assert_eq!(s.minibatches, 4 * 2048 / 256);
    }
}

#[test]
fn safetensors_round_trip_restores_both_networks_and_the_optimiser() {
    let mut rng = ChaCha8Rng::seed_from_u64(10);
    let mut rnd = Rnd::new(OBS, cfg(), 6).unwrap();
    let x = states(64, 0.0, &mut rng);
    rnd.train(&x).unwrap();
    let bytes = rnd.to_safetensors().unwrap();
    let mut other = Rnd::new(OBS, cfg(), 99).unwrap();
    other.load_safetensors(&bytes).unwrap();
    other.set_shuffle_rng(rnd.shuffle_rng().clone());
    assert_eq!(other.model, rnd.model);
    let (s1, s2) = (rnd.train(&x).unwrap(), other.train(&x).unwrap());
    assert_eq!(s1, s2);
    assert_eq!(other.model, rnd.model);
    let mut small = Rnd::new(OBS, RndConfig { feature_dim: 3, ..cfg() }, 1).unwrap();
    let kept = small.model.clone();
    assert!(small.load_safetensors(&bytes).is_err());
    assert_eq!(small.model, kept);
}

#[test]
fn bad_batches_are_errors() {
    let mut rnd = Rnd::new(OBS, cfg(), 1).unwrap();
    assert!(rnd.train(&[0.0; OBS + 1]).is_err());
    assert!(rnd.train(&[f32::NAN; OBS]).is_err());
    assert!(rnd.rewards(&[]).is_err());
}
