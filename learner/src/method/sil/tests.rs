//! Self-imitation: which steps get a return, the gradient against central differences, the
//! buffer's FIFO, that training imitates the good steps and leaves the others, and that the
//! rejection draws are uniform over the good steps and evaluate few of a large buffer.
use super::*;
use crate::config::PpoConfig;
use crate::rl::batch::Segment;

fn batch(t: usize, k: usize, terminated: Vec<u8>, truncated: Vec<u8>) -> Batch {
    let n = t * k;
    Batch {
        obs_dim: 1,
        act_dim: 1,
        obs: (0..n).map(|i| i as f32 / 10.0).collect(),
        next_obs: vec![0.0; n],
        actions: (0..n).map(|i| -(i as f32) / 10.0).collect(),
        behavior_logp: vec![0.0; n],
        selected: vec![0; n],
        kl: vec![0.0; n],
        rewards: vec![0.0; n],
        terminated,
        truncated,
        segments: vec![Segment { actor: "a".into(), t, k, start: 0, version: 0 }],
        total_lag: 0,
    }
}

#[test]
fn returns_run_back_from_terminations_only() {
    // Rows t·2 + j. Env 0 terminates at t = 2, then runs unfinished; env 1 is truncated at
    // t = 1 and terminates at t = 4.
    let mut term = vec![0u8; 10];
    let mut trunc = vec![0u8; 10];
    term[4] = 1;
    trunc[3] = 1;
    term[9] = 1;
    let b = batch(5, 2, term, trunc);
    let r: Vec<f32> = (0..10).map(|i| i as f32).collect();
    let g = 0.5f32;
    let got = terminated_returns(&b, &r, g);
    let r9 = 9.0;
    let r7 = 7.0 + g * r9;
    let r5 = 5.0 + g * r7;
    let want = vec![(0, 0.0 + g * (2.0 + g * 4.0)), (2, 2.0 + g * 4.0), (4, 4.0), (5, r5), (7, r7), (9, r9)];
    assert_eq!(got, want);
}

#[test]
fn the_buffer_keeps_the_newest_steps() {
    let cfg = SilConfig { weight: 1.0, capacity: 4, ..SilConfig::default() };
    let mut sil = Sil::new(&cfg, 1, 1, 0);
    let mut term = vec![0u8; 6];
    term[5] = 1; // one episode of 6 steps, one env
    let b = batch(6, 1, term, vec![0; 6]);
    let r = vec![1.0f32; 6];
    assert_eq!(sil.add(&b, &r, 1.0), 6);
    assert_eq!(sil.len(), 4);
    // Rows 0-3 filled it, then rows 4 and 5 replaced the oldest two.
    assert_eq!(sil.obs, vec![0.4, 0.5, 0.2, 0.3]);
    assert_eq!(sil.returns, vec![2.0, 1.0, 4.0, 3.0], "R = steps to the end, γ = 1");
}

fn case() -> (ActorCritic, Vec<f32>, Vec<f32>, Vec<f32>) {
    let ac = ActorCritic::new(3, 2, &[5], 7).unwrap();
    let n = 12;
    let mut rng = ChaCha8Rng::seed_from_u64(9);
    let obs: Vec<f32> = (0..n * 3).map(|_| rng.random_range(-1.0..1.0)).collect();
    let actions: Vec<f32> = (0..n * 2).map(|_| rng.random_range(-1.0..1.0)).collect();
    // Half above V (≈ 0 at init), half below: both sides of the max.
    let returns: Vec<f32> = (0..n).map(|i| if i % 2 == 0 { 0.5 + i as f32 / 10.0 } else { -1.0 }).collect();
    (ac, obs, actions, returns)
}

fn terms(ac: &ActorCritic, obs: &[f32], actions: &[f32], returns: &[f32]) -> SilTerms {
    let mb = SilBatch { obs, actions, returns };
    loss_and_grad(ac, &mb, 0.7, 0.3, &mut SilWork::default(), &mut ac.zero_grads()).unwrap()
}

/// Central differences: the policy and log σ against the policy term (c is a constant there, as
/// in the paper), the value net against the value term.
#[test]
fn gradcheck_against_central_differences() {
    let (ac, obs, actions, returns) = case();
    let mut g = ac.zero_grads();
    let mb = SilBatch { obs: &obs, actions: &actions, returns: &returns };
    loss_and_grad(&ac, &mb, 0.7, 0.3, &mut SilWork::default(), &mut g).unwrap();
    let h = 1e-3f32;
    for (which, an) in [(0, &g.policy), (1, &g.log_std), (2, &g.value)] {
        let inf = an.iter().fold(0.0f64, |m, &v| m.max((v as f64).abs()));
        assert!(inf > 1e-4, "tensor {which}: the gradient must not vanish in the test case");
        for (i, &a) in an.iter().enumerate() {
            let mut acs = [ac.clone(), ac.clone()];
            for (x, s) in acs.iter_mut().zip([h, -h]) {
                match which {
                    0 => x.policy.params_mut()[i] += s,
                    1 => x.log_std[i] += s,
                    _ => x.value.params_mut()[i] += s,
                }
            }
            let l = |x: &ActorCritic| {
                let t = terms(x, &obs, &actions, &returns);
                if which == 2 {
                    t.value_loss
                } else {
                    t.policy_loss
                }
            };
            let fd = (l(&acs[0]) - l(&acs[1])) / (2.0 * h as f64);
            let tol = 2e-3 * (a as f64).abs().max(fd.abs()) + 1e-3 * inf;
            assert!((a as f64 - fd).abs() <= tol, "tensor {which}[{i}]: analytic {a} fd {fd}");
        }
    }
}

#[test]
fn training_imitates_steps_that_beat_the_value_and_only_those() {
    let ppo = PpoConfig { hidden: vec![16], ..PpoConfig::default() };
    let mut learner = PpoLearner::new(1, 1, ppo, 3).unwrap();
    let cfg =
        SilConfig { weight: 1.0, value_coef: 0.5, capacity: 100, updates: 50, minibatch_size: 8, learn_std: true };
    let mut sil = Sil::new(&cfg, 1, 1, 1);
    // Env 0: an episode ending with +1 from states 0.0..0.3, actions −0.0..−0.3; env 1: one
    // ending with −1.
    let mut term = vec![0u8; 8];
    term[6] = 1;
    term[7] = 1;
    let b = batch(4, 2, term, vec![0; 8]);
    let r = [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0, -1.0];
    assert_eq!(sil.add(&b, &r, 1.0), 8);
    let norm = ObsNormalizer::new(1);
    let good: Vec<usize> = (0..8).step_by(2).collect();
    let logp = |l: &PpoLearner, rows: &[usize]| -> Vec<f32> {
        let mut w = MlpWork::default();
        let obs: Vec<f32> = rows.iter().map(|&i| b.obs[i]).collect();
        let mu = l.ac.policy_mean(&obs, rows.len(), &mut w).unwrap().to_vec();
        rows.iter().zip(&mu).map(|(&i, &m)| dist::log_prob(&[b.actions[i]], &[m], &l.ac.log_std)).collect()
    };
    let (before_good, before_v) = (logp(&learner, &good), learner.values(&[0.0], 1).unwrap()[0]);
    let s = sil.train(&mut learner, &norm).unwrap();
    assert_eq!((s.buffered, s.evaluated, s.positive), (8, 8, 4.0), "{s:?}");
    assert!(s.advantage > 0.0 && s.grad_norm > 0.0, "{s:?}");
    let after_good = logp(&learner, &good);
    assert!(after_good.iter().zip(&before_good).all(|(a, b)| a > b), "{before_good:?} → {after_good:?}");
    assert!(learner.values(&[0.0], 1).unwrap()[0] > before_v, "V moves up toward R = 1");
    // Nothing to imitate: all returns below V.
    let mut none = Sil::new(&cfg, 1, 1, 1);
    none.add(&b, &[0.0, -5.0, 0.0, -5.0, 0.0, -5.0, -5.0, -5.0], 1.0);
    let s = none.train(&mut learner, &norm).unwrap();
    assert_eq!(s.positive, 0.0);
}

#[test]
fn without_learn_std_imitation_moves_the_mean_and_not_sigma() {
    // Steps far from a fresh πi's mean (μ ≈ 0, σ = 1): imitating them widens σ unless told not to.
    let mut sil = filled(64, 1, 8);
    sil.actions = vec![3.0; 64];
    let train = |learn_std: bool| {
        let (mut learner, norm) = small_learner();
        let mut s = sil.clone();
        s.cfg.learn_std = learn_std;
        s.train(&mut learner, &norm).unwrap();
        let mu = learner.ac.policy_mean(&[0.5], 1, &mut MlpWork::default()).unwrap()[0];
        (mu, learner.ac.log_std[0])
    };
    let (fresh, _) = small_learner();
    let mu0 = fresh.ac.policy_mean(&[0.5], 1, &mut MlpWork::default()).unwrap()[0];
    let (mu_std, log_std) = train(true);
    let (mu_mean_only, fixed) = train(false);
    assert!(log_std > fresh.ac.log_std[0], "σ widens toward actions 3σ away: {log_std}");
    assert_eq!(fixed, fresh.ac.log_std[0], "a fresh Adam has no momentum to move σ with");
    assert!(mu_mean_only > mu0 && mu_std > mu0, "the mean moves toward 3 either way");
}

/// A buffer of `n` steps filled directly: every `every`-th step's return far above any V of a
/// fresh net, the others far below.
fn filled(n: usize, every: usize, seed: u64) -> Sil {
    let cfg = SilConfig { weight: 1.0, capacity: n, ..SilConfig::default() };
    let mut sil = Sil::new(&cfg, 1, 1, seed);
    sil.obs = (0..n).map(|i| (i % 17) as f32 / 17.0).collect();
    sil.actions = vec![0.0; n];
    sil.returns = (0..n).map(|i| if i % every == 0 { 100.0 } else { -100.0 }).collect();
    sil
}

/// A fresh πi on 1-d observations, with identity normalisation.
fn small_learner() -> (PpoLearner, ObsNormalizer) {
    let ppo = PpoConfig { hidden: vec![8], ..PpoConfig::default() };
    (PpoLearner::new(1, 1, ppo, 3).unwrap(), ObsNormalizer::new(1))
}

#[test]
fn draws_are_uniform_over_the_positive_steps() {
    let (mut learner, norm) = small_learner();
    // 250 positive steps of 1,000; 50,000 draws: every step gets evaluated, then the rest come
    // from the explicit list.
    let mut sil = filled(1000, 4, 5);
    let d = sil.draw_positive(&mut learner, &norm, 50_000).unwrap();
    assert_eq!((d.picks.len(), d.evaluated), (50_000, 1000));
    assert_eq!(d.positive_share, 0.25);
    let mut counts = vec![0usize; 1000];
    d.picks.iter().for_each(|&i| counts[i] += 1);
    assert!(counts.iter().enumerate().all(|(i, &c)| (c > 0) == (i % 4 == 0)), "positives only, each of them");
    // Uniform: χ² over the 250 positives (mean 200 each) below its 99.9 % quantile (≈ 330).
    let chi2: f64 = counts.iter().step_by(4).map(|&c| (c as f64 - 200.0).powi(2) / 200.0).sum();
    assert!(chi2 < 330.0, "χ² = {chi2}");
}

#[test]
fn few_draws_evaluate_few_steps() {
    let (mut learner, norm) = small_learner();
    let mut sil = filled(100_000, 2, 6);
    let d = sil.draw_positive(&mut learner, &norm, 512).unwrap();
    assert_eq!(d.picks.len(), 512);
    assert!(d.picks.iter().all(|&i| i % 2 == 0));
    assert!(d.evaluated < 5_000, "evaluated {} of 100,000 for 512 draws at a half share", d.evaluated);
    assert!((d.positive_share - 0.5).abs() < 0.1, "{}", d.positive_share);
    // None positive: nothing drawn, every step evaluated once, no endless loop.
    let mut none = filled(3000, usize::MAX, 7);
    none.returns[0] = -100.0;
    let d = none.draw_positive(&mut learner, &norm, 512).unwrap();
    assert_eq!((d.picks.len(), d.evaluated, d.positive_share), (0, 3000, 0.0));
}
