//! The curiosity bonuses: a zero intrinsic weight is plain PPO to the bit, a positive one moves
//! πi, each kind trains what it should and survives a checkpoint, and the config refuses a
//! bonus outside M1.

use super::super::tests::{batch, config, round_trip, spaces, untimed};
use super::*;
use crate::config::{BonusKind, Config};
use crate::method::curiosity::Curiosity;
use crate::method::Algo;
use valex_protocol::Method;

fn m1(kind: BonusKind, intrinsic_coef: f32, extrinsic_coef: Option<f32>) -> Config {
    let mut c = config();
    c.run.method = Method::M1;
    c.bonus = BonusConfig { kind, intrinsic_coef, extrinsic_coef };
    c.rnd.minibatch_size = 16;
    c.validate().unwrap();
    c
}

/// c_i = 0 (and c_x = 1 for RND) leaves πi's advantages those of plain PPO: the same update.
/// c_i > 0 changes it, so the bonus reaches πi.
#[test]
fn zero_weight_is_plain_ppo_and_a_positive_one_moves_pi() {
    let plain = m1(BonusKind::None, 1.0, None);
    for kind in [BonusKind::Icm, BonusKind::Rnd] {
        let cx = (kind == BonusKind::Rnd).then_some(1.0);
        let mut p = Algo::new(&plain, spaces()).unwrap();
        let mut z = Algo::new(&m1(kind, 0.0, cx), spaces()).unwrap();
        let mut b = Algo::new(&m1(kind, 1.0, cx), spaces()).unwrap();
        for (v, seed) in [(0, 1), (1, 2)] {
            let x = batch(v, seed);
            for a in [&mut p, &mut z, &mut b] {
                a.update(&x, v, 0.25 * v as f64).unwrap();
            }
        }
        assert_eq!(p.exploit.ac, z.exploit.ac, "{kind:?} with c_i = 0");
        assert_ne!(p.exploit.ac, b.exploit.ac, "{kind:?} with c_i = 1");
        assert!(p.curiosity.is_none() && b.curiosity.is_some() && b.explore.is_none());
    }
}

#[test]
fn each_bonus_trains_its_model_reports_it_and_survives_a_checkpoint() {
    for (kind, model_file, metric) in
        [(BonusKind::Icm, "icm.safetensors", "icm/forward_loss"), (BonusKind::Rnd, "rnd.safetensors", "rnd/loss")]
    {
        let cfg = m1(kind, 0.5, None);
        let mut a = Algo::new(&cfg, spaces()).unwrap();
        let s0 = a.update(&batch(0, 1), 0, 0.0).unwrap();
        let names: Vec<String> = s0.scalars().into_iter().map(|(k, _)| k).collect();
        assert!(names.iter().any(|n| n == metric), "{metric} missing from {names:?}");
        assert!(!names.iter().any(|n| n.starts_with("selector/kl")), "no selector in M1: {names:?}");
        assert_eq!(names.iter().any(|n| n == "exploit/intrinsic_value_loss"), kind == BonusKind::Rnd);
        assert!(s0.intrinsic_raw_mean > 0.0 && a.last_intrinsic().is_some());
        let files: Vec<&str> = a.state().unwrap().files.iter().map(|(n, _)| *n).collect();
        let mut want = vec!["exploit.safetensors", model_file];
        if kind == BonusKind::Rnd {
            want.push("intrinsic_value.safetensors");
        }
        assert_eq!(files, want);
        let mut b = round_trip(&a, &cfg).unwrap();
        let next = batch(1, 2);
        assert_eq!(untimed(a.update(&next, 1, 0.5).unwrap()), untimed(b.update(&next, 1, 0.5).unwrap()), "{kind:?}");
        assert_eq!(a.exploit.ac, b.exploit.ac);
        assert_eq!(a.norm.intrinsic, b.norm.intrinsic);
        if let (Some(Curiosity::Rnd(x)), Some(Curiosity::Rnd(y))) = (&a.curiosity, &b.curiosity) {
            assert_eq!(x.model, y.model);
        }
        // A plain-PPO state cannot be restored with a bonus: the error names the missing file.
        let plain = m1(BonusKind::None, 1.0, None);
        let e = round_trip(&Algo::new(&plain, spaces()).unwrap(), &cfg).err().expect("plain state restored");
        assert!(format!("{e:#}").contains(model_file), "{e:#}");
    }
}

/// πe can take RND's reward instead of the ICM's.
#[test]
fn explore_can_draw_its_reward_from_rnd() {
    let mut cfg = config();
    cfg.explore.intrinsic = crate::config::Intrinsic::Rnd;
    cfg.rnd.minibatch_size = 16;
    let mut a = Algo::new(&cfg, spaces()).unwrap();
    assert!(matches!(a.curiosity, Some(Curiosity::Rnd(_))));
    let s = a.update(&batch(0, 1), 0, 0.0).unwrap();
    assert!(s.rnd.is_some() && s.icm.is_none() && s.explore.is_some());
    let b = round_trip(&a, &cfg).unwrap();
    assert!(matches!(b.curiosity, Some(Curiosity::Rnd(_))));
}

#[test]
fn the_config_refuses_a_bonus_outside_m1_and_bad_weights() {
    let parse = |extra: &str, method: &str| {
        let text = format!(
            "[run]\nname = \"b\"\nmethod = \"{method}\"\nseed = 1\ntotal_steps = 4096\n[env]\nid = \"Test-v0\"\n{extra}"
        );
        Config::parse(&text).and_then(|c| c.validate().map(|_| c))
    };
    assert!(parse("[bonus]\nkind = \"rnd\"\n", "m1").is_ok());
    let e = parse("[bonus]\nkind = \"icm\"\n", "m2").err().unwrap();
    assert!(format!("{e:#}").contains("run.method = \"m1\""), "{e:#}");
    assert!(parse("[bonus]\nkind = \"icm\"\nintrinsic_coef = -1.0\n", "m1").is_err());
    let e = parse("[bonus]\nkind = \"icm\"\nextrinsic_coef = 2.0\n", "m1").err().unwrap();
    assert!(format!("{e:#}").contains("\"rnd\" only"), "{e:#}");
    assert!(parse("[bonus]\nkind = \"count\"\n", "m1").is_err());
    assert!(parse("[rnd]\nupdate_proportion = 0.0\n", "m1").is_err());
    assert!(parse("[explore]\nintrinsic = \"rnd\"\n", "m2").is_ok());
}
