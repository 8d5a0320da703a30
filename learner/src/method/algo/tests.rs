//! Every M2 and M3 component survives [`Algo::state`] and [`Algo::restore`]: an update on one
//! fixed batch after the round trip equals the same update without it, to the bit. Also the
//! components' seeds and `policy_data`.
use super::*;
use crate::config::ImprovingConfig;
use crate::method::AlgoState;
use crate::rl::dist;
use anyhow::Context;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::path::Path;
use valex_protocol::Rollout;

/// Through `state()` and `restore()`, the state through JSON as a checkpoint keeps it.
pub(super) fn round_trip(a: &Algo, cfg: &Config) -> Result<Algo> {
    let saved = a.state()?;
    let state: AlgoState = serde_json::from_str(&serde_json::to_string(&saved.state)?)?;
    let mut b = Algo::new(cfg, a.spaces.clone())?;
    let read = |name: &str| {
        saved.files.iter().find(|(n, _)| *n == name).map(|(_, b)| b.clone()).with_context(|| format!("no {name}"))
    };
    b.restore(&state, read)?;
    Ok(b)
}

/// M2's ICM.
fn icm(a: &Algo) -> &crate::method::icm::Icm {
    match a.curiosity.as_ref() {
        Some(Curiosity::Icm(icm)) => icm,
        _ => panic!("no ICM"),
    }
}

const D: usize = 3;
const A: usize = 2;

pub(super) fn config() -> Config {
    let c = Config::parse(
        "[run]\nname = \"ck\"\nmethod = \"m2\"\nseed = 5\ntotal_steps = 4096\n[env]\nid = \"Test-v0\"\n\
         [ppo]\nnum_minibatches = 4\nupdate_epochs = 2\nhidden = [8]\n[icm]\nminibatch_size = 16\nepochs = 2\n",
    )
    .unwrap();
    c.validate().unwrap();
    c
}

pub(super) fn spaces() -> Spaces {
    Spaces {
        env_id: "Test-v0".into(),
        obs_dim: D,
        obs_layout: String::new(),
        act_dim: A,
        act_low: vec![-1.0; A],
        act_high: vec![1.0; A],
    }
}

/// A chunk of version `v` with random content, a termination and a truncation in it.
pub(super) fn batch(v: u64, seed: u64) -> Batch {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let (t, k) = (16usize, 2usize);
    let mut f = |n: usize, s: f32| -> Vec<f32> { (0..n).map(|_| rng.random_range(-s..s)).collect() };
    let mut terminated = vec![0u8; t * k];
    let mut truncated = vec![0u8; t * k];
    terminated[5] = 1;
    truncated[20] = 1;
    let r = Rollout {
        actor_id: "a0".into(),
        policy_version: v,
        chunk_seq: v,
        t: t as u32,
        k: k as u32,
        obs_dim: D as u32,
        act_dim: A as u32,
        obs: f((t + 1) * k * D, 2.0),
        actions: f(t * k * A, 1.5),
        behavior_logp: f(t * k, 1.0).iter().map(|x| x - 2.0).collect(),
        selected: (0..t * k).map(|i| (i % 3 == 0) as u8).collect(),
        kl: f(t * k, 0.5).iter().map(|x| x.abs()).collect(),
        rewards: f(t * k, 1.0),
        terminated,
        truncated,
        final_obs: f(2 * D, 2.0),
    };
    Batch::assemble(std::slice::from_ref(&r), v)
}

pub(super) fn untimed(mut s: UpdateStats) -> String {
    s.timings.clear();
    serde_json::to_string(&s).unwrap()
}

/// M3 on demonstrations written into `dir`.
fn m3_config(dir: &Path) -> Config {
    std::fs::create_dir_all(dir).unwrap();
    let demos = dir.join("demos.npz");
    crate::method::demos::testing::simple(&demos, "Test-v0", 40, D, A, &|i| ((i * 7919) % 13) as f32 * 0.2 - 1.0);
    let mut c = config();
    c.run.method = valex_protocol::Method::M3;
    c.gail.demos = Some(demos);
    c.gail.minibatch_size = 8;
    c.validate().unwrap();
    c
}

#[test]
fn checkpoint_round_trip_restores_every_m3_component() {
    let dir = std::env::temp_dir().join(format!("valex-ck3-{}", std::process::id()));
    let cfg = m3_config(&dir);
    let mut a = Algo::new(&cfg, spaces()).unwrap();
    assert!(a.gail.is_some());
    let s0 = a.update(&batch(0, 1), 0, 0.0).unwrap();
    let g = s0.gail.expect("M3 trains the discriminator");
    assert!(g.minibatches == 4 && g.loss.is_finite(), "{g:?}");
    let names: Vec<String> = s0.scalars().into_iter().map(|(k, _)| k).collect();
    for k in ["gail/loss", "gail/expert_accuracy", "gail/reward_scaled_mean", "time/update/gail", "icm/forward_loss"] {
        assert!(names.iter().any(|n| n == k), "{k} missing from {names:?}");
    }
    assert!(a.state().unwrap().files.iter().any(|(n, _)| *n == "gail.safetensors"));
    let mut b = round_trip(&a, &cfg).unwrap();
    let next = batch(1, 2);
    assert_eq!(untimed(a.update(&next, 1, 0.5).unwrap()), untimed(b.update(&next, 1, 0.5).unwrap()));
    assert_eq!(a.gail.as_ref().unwrap().gail.disc, b.gail.as_ref().unwrap().gail.disc);
    assert_eq!(a.norm.gail, b.norm.gail);
    assert_eq!(a.exploit.ac, b.exploit.ac);
    // An M2 state cannot be restored as M3: the error names the missing file.
    let e = round_trip(&Algo::new(&config(), spaces()).unwrap(), &cfg).err().expect("M2 state restored as M3");
    assert!(format!("{e:#}").contains("gail.safetensors"), "{e:#}");
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn m3_refuses_demonstrations_of_another_env_or_shape() {
    let dir = std::env::temp_dir().join(format!("valex-ck3d-{}", std::process::id()));
    let cfg = m3_config(&dir);
    let other = Spaces { env_id: "Other-v0".into(), ..spaces() };
    let e = Algo::new(&cfg, other).err().unwrap();
    assert!(format!("{e:#}").contains("recorded on Test-v0"), "{e:#}");
    let wide = Spaces { obs_dim: D + 1, ..spaces() };
    let e = Algo::new(&cfg, wide).err().unwrap();
    assert!(format!("{e:#}").contains("environment's are 4 and 2"), "{e:#}");
    let mut none = cfg.clone();
    none.gail.demos = None;
    assert!(format!("{:#}", none.validate().unwrap_err()).contains("gail.demos"));
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn checkpoint_round_trip_restores_every_m2_component() {
    let cfg = config();
    let mut a = Algo::new(&cfg, spaces()).unwrap();
    assert!(a.explore.is_some() && a.curiosity.is_some());
    a.update(&batch(0, 1), 0, 0.0).unwrap();
    let files: Vec<&str> = a.state().unwrap().files.iter().map(|(n, _)| *n).collect();
    assert_eq!(files, ["exploit.safetensors", "explore.safetensors", "icm.safetensors"]);
    let mut b = round_trip(&a, &cfg).unwrap();
    let next = batch(1, 2);
    let sa = a.update(&next, 1, 0.5).unwrap();
    let sb = b.update(&next, 1, 0.5).unwrap();
    assert_eq!(untimed(sa), untimed(sb));
    assert_eq!(a.exploit.ac, b.exploit.ac);
    assert_eq!(a.explore.as_ref().unwrap().ac, b.explore.as_ref().unwrap().ac);
    assert_eq!(icm(&a).model, icm(&b).model);
    assert_eq!(a.norm.obs, b.norm.obs);
    assert_eq!(a.norm.extrinsic, b.norm.extrinsic);
    assert_eq!(a.norm.intrinsic, b.norm.intrinsic);
    // Parameters alone (fresh optimisers and shuffles) give another update: the check has teeth.
    let mut c = round_trip(&a, &cfg).unwrap();
    let fresh = Algo::new(&cfg, spaces()).unwrap();
    c.exploit = crate::method::ppo::PpoLearner::from_model(c.exploit.ac.clone(), cfg.ppo.clone(), 77);
    let mut fresh_icm = icm(&fresh).clone();
    fresh_icm.model = icm(&c).model.clone();
    c.curiosity = Some(Curiosity::Icm(Box::new(fresh_icm)));
    c.update(&next, 1, 0.5).unwrap();
    assert_ne!(c.exploit.ac, a.exploit.ac);
    assert_ne!(icm(&c).model, icm(&a).model);
    // An M1 state cannot be restored as M2: the error names the missing file.
    let m1 = Config {
        run: crate::config::RunConfig { method: valex_protocol::Method::M1, ..cfg.run.clone() },
        ..cfg.clone()
    };
    let e = round_trip(&Algo::new(&m1, spaces()).unwrap(), &cfg).err().expect("M1 state restored as M2");
    assert!(format!("{e:#}").contains("explore.safetensors"), "{e:#}");
}

#[test]
fn identical_seeds_would_never_exploit_so_components_draw_their_own() {
    let cfg = config();
    let a = Algo::new(&cfg, spaces()).unwrap();
    let pe = &a.explore.as_ref().unwrap().ac;
    assert_ne!(a.exploit.ac.policy, pe.policy, "πe draws its own seed");
    let same = crate::method::ppo::ActorCritic::new(D, A, &cfg.ppo.hidden, cfg.run.seed).unwrap();
    assert_eq!(same, a.exploit.ac, "πi keeps the run seed");
    let obs = vec![0.3f32; 4 * D];
    let kl = crate::method::selector::divergences(&a.exploit.ac, &same, &obs, 4, &mut crate::nn::MlpWork::default())
        .unwrap();
    assert!(kl
        .iter()
        .all(|&d| crate::method::selector::choose(d, cfg.selector.lambda) == crate::method::selector::EXPLORE));
}

#[test]
fn own_policy_data_trains_each_policy_on_its_own_steps() {
    let cfg = Config {
        selector: crate::config::SelectorConfig { policy_data: crate::config::PolicyData::Own, ..Default::default() },
        ..config()
    };
    let mut a = Algo::new(&cfg, spaces()).unwrap();
    let b = batch(0, 3);
    let s = a.update(&b, 0, 0.0).unwrap();
    let explore = b.selected.iter().filter(|&&x| x == 1).count();
    assert_eq!(s.exploit.samples, b.len() - explore);
    assert_eq!(s.explore.unwrap().samples, explore);
    let all = Algo::new(&config(), spaces()).unwrap().update(&b, 0, 0.0).unwrap();
    assert_eq!((all.exploit.samples, all.explore.unwrap().samples), (b.len(), b.len()));
}

#[test]
fn adaptive_lambda_targets_the_exploit_share_and_survives_a_checkpoint() {
    use crate::method::selector::{choose, divergences};
    let mut cfg = config();
    cfg.selector.target_exploit_share = Some(0.3);
    let mut a = Algo::new(&cfg, spaces()).unwrap();
    let b = batch(0, 3);
    let s = a.update(&b, 0, 0.0).unwrap();
    let lambda = a.lambda();
    assert_eq!(s.lambda_next, Some(lambda as f64));
    assert_ne!(lambda, cfg.selector.lambda);
    // Under the updated policies and the statistics the next weights ship, D > λ on ~30 % of
    // the batch's states (the quantile's index rounds, λ rounds to f32).
    let mut obs = vec![0f32; b.len() * D];
    a.norm.obs.normalize(&b.obs, &mut obs).unwrap();
    let pe = &a.explore.as_ref().unwrap().ac;
    let d = divergences(&a.exploit.ac, pe, &obs, b.len(), &mut MlpWork::default()).unwrap();
    let share = d.iter().filter(|&&x| choose(x, lambda) == EXPLOIT).count() as f64 / b.len() as f64;
    assert!((share - 0.3).abs() <= 1.5 / b.len() as f64, "exploit share {share} at λ = {lambda}");
    assert_eq!(round_trip(&a, &cfg).unwrap().lambda(), lambda, "λ is in the checkpoint");
    // Without a target, λ stays the configured one and is not reported.
    let mut fixed = Algo::new(&config(), spaces()).unwrap();
    assert_eq!(fixed.update(&b, 0, 0.0).unwrap().lambda_next, None);
    assert_eq!(fixed.lambda(), config().selector.lambda);
}

#[test]
fn stuck_schedule_sets_the_share_lambda_aims_at_and_survives_a_checkpoint() {
    let mut cfg = config();
    cfg.selector.target_exploit_share = Some(0.9);
    cfg.selector.stuck_share = Some(0.2);
    cfg.selector.patience = 1;
    cfg.validate().unwrap();
    let mut a = Algo::new(&cfg, spaces()).unwrap();
    let b = batch(0, 3);
    let s = a.update(&b, 0, 0.0).unwrap();
    assert_eq!(s.target_share, Some(0.9), "no earlier window yet: improving");
    // The same batch again: the last iteration (patience 1) earned no more than the one before.
    let s = a.update(&b, 1, 0.1).unwrap();
    assert_eq!(s.target_share, Some(0.2));
    let names: Vec<String> = s.scalars().into_iter().map(|(k, _)| k).collect();
    assert!(names.iter().any(|n| n == "selector/target_share") && names.iter().any(|n| n == "selector/own_reward"));
    let mut r = round_trip(&a, &cfg).unwrap();
    let next = batch(2, 4);
    assert_eq!(untimed(a.update(&next, 2, 0.2).unwrap()), untimed(r.update(&next, 2, 0.2).unwrap()));
    assert_eq!(a.lambda(), r.lambda());
    // M1 has no πe to share steps with: the switch is inert there.
    cfg.run.method = valex_protocol::Method::M1;
    let mut m1 = Algo::new(&cfg, spaces()).unwrap();
    assert_eq!(m1.update(&b, 0, 0.0).unwrap().target_share, None);
}

#[test]
fn the_stuck_test_reads_the_gail_reward_with_the_extrinsic_signal() {
    use crate::config::StuckSignal;
    let dir = std::env::temp_dir().join(format!("valex-stuck3-{}", std::process::id()));
    let mut cfg = m3_config(&dir);
    cfg.selector.target_exploit_share = Some(0.9);
    cfg.selector.stuck_share = Some(0.5);
    cfg.reward.gail_weight = 0.5;
    // Before πi's first success: no env reward, every step πi's.
    let mut b = batch(0, 3);
    b.rewards.iter_mut().for_each(|r| *r = 0.0);
    b.selected.iter_mut().for_each(|c| *c = EXPLOIT);
    let own = |cfg: &Config| {
        let s = Algo::new(cfg, spaces()).unwrap().update(&b, 0, 0.0).unwrap();
        (s.own_reward.unwrap(), s.gail_raw_mean)
    };
    assert_eq!(own(&cfg).0, 0.0, "the env signal sees nothing to improve on");
    cfg.selector.stuck_signal = StuckSignal::Extrinsic;
    let (signal, gail) = own(&cfg);
    assert!(gail > 0.0 && (signal - 0.5 * gail).abs() < 1e-6 * gail, "{signal} against w_gail · {gail}");
    // Without a discriminator the extrinsic signal is the env reward.
    let mut m2 = config();
    m2.selector.target_exploit_share = Some(0.9);
    m2.selector.stuck_share = Some(0.5);
    let env = Algo::new(&m2, spaces()).unwrap().update(&batch(0, 3), 0, 0.0).unwrap().own_reward;
    m2.selector.stuck_signal = StuckSignal::Extrinsic;
    assert_eq!(Algo::new(&m2, spaces()).unwrap().update(&batch(0, 3), 0, 0.0).unwrap().own_reward, env);
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn non_episodic_targets_treat_terminations_as_time_limits() {
    let mut a = Algo::new(&config(), spaces()).unwrap();
    let b = batch(0, 3);
    let mut as_limits = b.clone();
    for i in 0..b.len() {
        as_limits.truncated[i] |= as_limits.terminated[i];
        as_limits.terminated[i] = 0;
    }
    let t = |a: &mut Algo, b: &Batch, episodic: bool| {
        targets(&mut a.exploit, &streams(b), &b.rewards, b, episodic, OffPolicy::Gae).unwrap().advantages
    };
    let non = t(&mut a, &b, false);
    assert_eq!(non, t(&mut a, &as_limits, true));
    assert_ne!(non, t(&mut a, &b, true), "the batch has a termination");
}

/// The batch's raw s, s' and rewards as the streams (the targets' tests need no normalisation).
fn streams(b: &Batch) -> Streams<'_> {
    Streams { obs: &b.obs, next_obs: &b.next_obs, unit_actions: &b.actions, extrinsic: &b.rewards }
}

#[test]
fn vtrace_targets_are_gae_where_pi_would_act_and_stop_where_it_would_not() {
    let mut a = Algo::new(&config(), spaces()).unwrap();
    let b = batch(0, 3);
    let t = |a: &mut Algo, b: &Batch, vtrace: bool| {
        let off = if vtrace { OffPolicy::Vtrace } else { OffPolicy::Gae };
        targets(&mut a.exploit, &streams(b), &b.rewards, b, true, off)
    };
    let gae = t(&mut a, &b, false).unwrap();
    // μ far below π on every action: every ρ clips to 1, GAE to the bit.
    let mut likely = b.clone();
    likely.behavior_logp.iter_mut().for_each(|l| *l = -1e3);
    let v = t(&mut a, &likely, true).unwrap();
    assert_eq!((v.advantages, v.returns), (gae.advantages.clone(), gae.returns.clone()));
    // μ far above π: ρ = 0, no advantage, and the value target is V itself.
    let mut unlikely = b.clone();
    unlikely.behavior_logp.iter_mut().for_each(|l| *l = 1e3);
    let v = t(&mut a, &unlikely, true).unwrap();
    assert!(v.advantages.iter().all(|&x| x == 0.0));
    assert_eq!(v.returns, gae.values);
    // The random batch lies in between: weighted, not cut.
    let v = t(&mut a, &b, true).unwrap();
    let rho = v.trace_mean.unwrap();
    assert!(rho > 0.0 && rho < 1.0, "mean ρ {rho}");
    assert_eq!(gae.trace_mean, None);
    assert_ne!(v.advantages, gae.advantages);
    assert!(v.advantages.iter().any(|&x| x != 0.0));
}

#[test]
fn clip_old_takes_ppo_ratio_against_the_policy_before_its_update() {
    let mut a = Algo::new(&config(), spaces()).unwrap();
    let b = batch(0, 3);
    let traced = |a: &mut Algo, off| targets(&mut a.exploit, &streams(&b), &b.rewards, &b, true, off).unwrap();
    let (v, old) = (traced(&mut a, OffPolicy::Vtrace), traced(&mut a, OffPolicy::VtraceClipOld));
    assert_eq!((&v.advantages, &v.returns, v.old_logp.as_ref()), (&old.advantages, &old.returns, None));
    let logp = old.old_logp.expect("log π_old for the ratio");
    let mu = a.exploit.ac.policy_mean(&b.obs, b.len(), &mut MlpWork::default()).unwrap().to_vec();
    for i in [0, 7, b.len() - 1] {
        let want = dist::log_prob(&b.actions[i * A..(i + 1) * A], &mu[i * A..(i + 1) * A], &a.exploit.ac.log_std);
        assert_eq!(logp[i], want);
    }
    // With μ = π_old the two clips are one: the same update to the bit.
    let mut on_policy = b.clone();
    on_policy.behavior_logp = logp;
    let updated = |off| {
        let mut c = config();
        c.selector.off_policy = off;
        let mut a = Algo::new(&c, spaces()).unwrap();
        a.update(&on_policy, 0, 0.0).unwrap();
        a.exploit.ac
    };
    assert_eq!(updated(OffPolicy::Vtrace), updated(OffPolicy::VtraceClipOld));
}

#[test]
fn vtrace_switch_moves_m2_and_not_m1() {
    let b = batch(0, 3);
    let updated = |cfg: &Config| {
        let mut a = Algo::new(cfg, spaces()).unwrap();
        a.update(&b, 0, 0.0).unwrap();
        a
    };
    let mut traced = config();
    traced.selector.off_policy = OffPolicy::Vtrace;
    let (plain, v) = (updated(&config()), updated(&traced));
    assert_ne!(plain.exploit.ac, v.exploit.ac);
    assert_ne!(plain.explore.as_ref().unwrap().ac, v.explore.as_ref().unwrap().ac);
    let names = |a: &mut Algo| a.update(&b, 1, 0.5).unwrap().scalars().into_iter().map(|(k, _)| k).collect::<Vec<_>>();
    let (mut plain, mut v) = (plain, v);
    assert!(
        names(&mut v).iter().any(|k| k == "exploit/vtrace_rho")
            && names(&mut v).iter().any(|k| k == "explore/vtrace_rho")
    );
    assert!(!names(&mut plain).iter().any(|k| k.ends_with("vtrace_rho")));
    let m1 = |mut c: Config| {
        c.run.method = valex_protocol::Method::M1;
        updated(&c).exploit.ac
    };
    assert_eq!(m1(config()), m1(traced), "M1 has no other policy to trace through");
}

#[test]
fn extrinsic_weight_moves_only_pi_e_and_zero_is_the_paper() {
    let b = batch(0, 3);
    let updated = |cfg: Config| {
        let mut a = Algo::new(&cfg, spaces()).unwrap();
        a.update(&b, 0, 0.0).unwrap();
        a
    };
    let paper = updated(config());
    let mut c = config();
    c.explore.extrinsic_weight = 0.5;
    let mixed = updated(c);
    assert_eq!(mixed.exploit.ac, paper.exploit.ac, "πi does not see β");
    assert_ne!(mixed.explore.as_ref().unwrap().ac, paper.explore.as_ref().unwrap().ac);
    let mut c = config();
    c.explore.episodic = false;
    assert_ne!(updated(c).explore.as_ref().unwrap().ac, paper.explore.as_ref().unwrap().ac);
}

#[test]
fn held_choices_skip_the_per_step_check() {
    let mut cfg = config();
    cfg.selector.segment = 16;
    let mut held = Algo::new(&cfg, spaces()).unwrap();
    assert_eq!(held.segment(), 16);
    // A held step's choice was made at its segment's start, so it is not compared per step.
    assert_eq!(held.update(&batch(0, 3), 0, 0.0).unwrap().selector_mismatch, None);
    let mut per_step = Algo::new(&config(), spaces()).unwrap();
    assert_eq!(per_step.segment(), 1, "the paper's rule by default");
    assert!(per_step.update(&batch(0, 3), 0, 0.0).unwrap().selector_mismatch.is_some());
}

/// The base of an `[improving]` preset: self-imitation on, πe on curiosity alone, choices held
/// 32 steps, a 0.5 share; improving, πe on the extrinsic advantage with non-episodic returns and
/// one epoch, no self-imitation, a 0.9 share, per-step choices.
fn gated() -> Config {
    let mut c = config();
    c.sil.weight = 1.0;
    c.sil.minibatch_size = 8;
    c.selector.target_exploit_share = Some(0.5);
    c.selector.segment = 32;
    c.improving = ImprovingConfig {
        patience: Some(1),
        extrinsic_weight: Some(1.0),
        episodic: Some(false),
        sil_weight: Some(0.0),
        target_exploit_share: Some(0.9),
        segment: Some(1),
        explore_update_epochs: Some(1),
        ..ImprovingConfig::default()
    };
    c.validate().unwrap();
    c
}

/// `batch(v, seed)` with every reward `r`.
fn paid(v: u64, seed: u64, r: f32) -> Batch {
    let mut b = batch(v, seed);
    b.rewards.iter_mut().for_each(|x| *x = r);
    b
}

/// Which of the two settings is in force: (improving, segment, πe's epochs, share, episodic).
fn settings(a: &Algo) -> (bool, u32, usize, Option<f64>, bool) {
    let on = a.sil.as_ref().is_some_and(|s| !s.active());
    (on, a.segment(), a.explore.as_ref().unwrap().cfg.update_epochs, a.choices.target, a.explore_cfg.episodic)
}

#[test]
fn improving_starts_on_the_base_settings_and_follows_progress_both_ways() {
    let cfg = gated();
    let mut a = Algo::new(&cfg, spaces()).unwrap();
    let base = (false, 32, 2, Some(0.5), true);
    assert_eq!(settings(&a), base, "nothing shown yet: explore");
    let s = a.update(&paid(0, 3, -1.0), 0, 0.0).unwrap();
    assert_eq!((s.improving, settings(&a)), (Some(false), base), "one window: nothing to compare");
    assert!(s.sil.is_some(), "the base settings imitate");
    let s = a.update(&paid(1, 4, 1.0), 1, 0.1).unwrap();
    assert_eq!((s.improving, settings(&a)), (Some(true), (true, 1, 1, Some(0.9), false)), "−1 → 1: progress");
    assert_eq!(s.target_share, Some(0.9));
    let s = a.update(&paid(2, 5, 1.0), 2, 0.2).unwrap();
    assert!(s.sil.is_none(), "trained under the improving settings: no self-imitation");
    assert_eq!((s.improving, settings(&a)), (Some(false), base), "1 → 1: stuck, the base settings are back");
    let names: Vec<String> = s.scalars().into_iter().map(|(k, _)| k).collect();
    assert!(names.iter().any(|n| n == "selector/improving") && names.iter().any(|n| n == "selector/own_reward"));
}

#[test]
fn a_run_that_never_shows_progress_is_the_base_run_to_the_bit() {
    let mut base = gated();
    base.improving = ImprovingConfig::default();
    let (mut gated, mut plain) = (Algo::new(&gated(), spaces()).unwrap(), Algo::new(&base, spaces()).unwrap());
    for v in 0..3 {
        let b = paid(v, 3 + v, 0.25);
        let (g, p) = (gated.update(&b, v, 0.0).unwrap(), plain.update(&b, v, 0.0).unwrap());
        assert_eq!(g.improving, Some(false));
        let json = |s: &UpdateStats| serde_json::to_string(&(&s.exploit, &s.explore, &s.sil, s.lambda_next)).unwrap();
        assert_eq!(json(&g), json(&p));
    }
    assert_eq!(gated.exploit.ac, plain.exploit.ac);
    assert_eq!(gated.explore.as_ref().unwrap().ac, plain.explore.as_ref().unwrap().ac);
    assert_eq!(gated.choices.lambda, plain.choices.lambda);
}

#[test]
fn the_progress_reading_survives_a_checkpoint() {
    let cfg = gated();
    let mut a = Algo::new(&cfg, spaces()).unwrap();
    a.update(&paid(0, 3, -1.0), 0, 0.0).unwrap();
    a.update(&paid(1, 4, 1.0), 1, 0.1).unwrap();
    let mut r = round_trip(&a, &cfg).unwrap();
    assert_eq!(settings(&r), settings(&a));
    assert!(settings(&r).0, "restored with the improving settings in force");
    // The windows came along too: the same next batch reads the same.
    let next = paid(2, 5, 1.0);
    assert_eq!(untimed(a.update(&next, 2, 0.2).unwrap()), untimed(r.update(&next, 2, 0.2).unwrap()));
    assert_eq!(settings(&r), settings(&a));
}

/// A model whose gradients stay non-finite no longer learns: its steps are skipped, counted, and
/// `guard.max_skipped_steps` of them in a row end the run. Before, Adam wrote the NaN into every
/// parameter and the run went on with a dead policy.
#[test]
fn non_finite_gradients_skip_steps_and_too_many_in_a_row_stop() {
    let mut a = Algo::new(&config(), spaces()).unwrap();
    a.update(&batch(0, 1), 0, 0.0).unwrap();
    assert!(a.skipped_steps().iter().all(|(_, s)| s.total == 0));
    a.check_skipped_steps(1).unwrap();
    a.exploit.ac.log_std[0] = f32::NAN;
    let _ = a.update(&batch(1, 2), 1, 0.5);
    let (_, s) = a.skipped_steps()[0];
    assert_eq!(s.in_a_row, 8, "every step of πi (2 epochs × 4 minibatches) skipped");
    assert!(a.exploit.ac.policy.params().iter().all(|x| x.is_finite()), "no NaN written");
    a.check_skipped_steps(9).unwrap();
    let e = a.check_skipped_steps(8).unwrap_err().to_string();
    assert!(e.starts_with("exploit: the last 8 optimiser steps"), "{e}");
}
