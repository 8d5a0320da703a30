//! Round trips of arbitrary valid messages, and hostile bytes: decoding returns the protocol's
//! own error and never panics, hangs or allocates beyond the payload.

use proptest::prelude::*;
use valex_protocol::*;

fn finite() -> impl Strategy<Value = f32> {
    -1e6f32..1e6f32
}

fn rollout() -> impl Strategy<Value = Rollout> {
    (1u32..5, 1u32..4, 1u32..6, 1u32..4, any::<u64>(), any::<u64>(), "[a-z0-9-]{1,12}").prop_flat_map(
        |(t, k, d, a, version, seq, actor)| {
            let steps = (t * k) as usize;
            (
                prop::collection::vec(finite(), ((t + 1) * k * d) as usize),
                prop::collection::vec(finite(), steps * a as usize),
                prop::collection::vec(finite(), steps),
                prop::collection::vec(0u8..2, steps),
                prop::collection::vec(0u8..2, steps),
                prop::collection::vec(0u8..2, steps),
                prop::collection::vec(finite(), steps),
            )
                .prop_flat_map(move |(obs, actions, logp, selected, term, trunc, rewards)| {
                    let done = term.iter().zip(&trunc).filter(|(a, b)| **a | **b != 0).count();
                    let actor = actor.clone();
                    prop::collection::vec(finite(), done * d as usize).prop_map(move |final_obs| Rollout {
                        actor_id: actor.clone(),
                        policy_version: version,
                        chunk_seq: seq,
                        t,
                        k,
                        obs_dim: d,
                        act_dim: a,
                        obs: obs.clone(),
                        actions: actions.clone(),
                        behavior_logp: logp.clone(),
                        selected: selected.clone(),
                        kl: logp.iter().map(|x| x.abs()).collect(),
                        rewards: rewards.clone(),
                        terminated: term.clone(),
                        truncated: trunc.clone(),
                        final_obs,
                    })
                })
        },
    )
}

fn policy(obs: u32, act: u32) -> impl Strategy<Value = PolicyParams> {
    (1u32..5).prop_flat_map(move |h| {
        (
            prop::collection::vec(finite(), (obs * h) as usize),
            prop::collection::vec(finite(), h as usize),
            prop::collection::vec(finite(), (h * act) as usize),
            prop::collection::vec(finite(), act as usize),
            prop::collection::vec(-5f32..1.0, act as usize),
        )
            .prop_map(move |(w1, b1, w2, b2, log_std)| PolicyParams {
                layers: vec![
                    Dense { in_dim: obs, out_dim: h, activation: Activation::Tanh, weight: w1, bias: b1 },
                    Dense { in_dim: h, out_dim: act, activation: Activation::Identity, weight: w2, bias: b2 },
                ],
                log_std,
            })
    })
}

fn weights() -> impl Strategy<Value = Weights> {
    (1u32..6, 1u32..4, any::<u64>(), prop_oneof![Just(Method::M1), Just(Method::M2), Just(Method::M3)], any::<bool>())
        .prop_flat_map(|(d, a, version, method, sync)| {
            (policy(d, a), policy(d, a), prop::collection::vec(finite(), d as usize), 0f32..10.0).prop_map(
                move |(exploit, explore, mean, lambda)| Weights {
                    version,
                    method,
                    lambda,
                    segment: (version % 7) as u32,
                    obs_dim: d,
                    act_dim: a,
                    act_low: vec![-1.0; a as usize],
                    act_high: vec![1.0; a as usize],
                    obs_norm: ObsNorm {
                        mean: mean.clone(),
                        var: mean.iter().map(|x| x.abs()).collect(),
                        eps: 1e-8,
                        clip: 10.0,
                    },
                    plan: RolloutPlan { steps_per_chunk: 64, sync },
                    exploit,
                    explore: (method != Method::M1).then_some(explore),
                },
            )
        })
}

proptest! {
    #[test]
    fn rollout_round_trips(r in rollout()) {
        let bytes = encode(&r);
        prop_assert_eq!(decode::<Rollout>(&bytes).unwrap(), r);
    }

    #[test]
    fn weights_round_trip(w in weights()) {
        let bytes = encode(&w);
        prop_assert_eq!(decode::<Weights>(&bytes).unwrap(), w);
    }

    #[test]
    fn episode_and_control_round_trip(ret in -1e9f64..1e9, len in any::<u32>(), share in 0f32..=1.0,
                                      success in any::<Option<bool>>(), req in any::<Option<u64>>(),
                                      target in prop::option::of("[a-z]{1,8}"), episodes in 1u32..100) {
        let e = EpisodeStats { actor_id: "a".into(), policy_version: 1, env_index: 0, episode_return: ret,
                               length: len, success, exploit_share: share, eval_request: req };
        prop_assert_eq!(decode::<EpisodeStats>(&encode(&e)).unwrap(), e);
        let c = Control { target, command: Command::Evaluate { request_id: 9, episodes, policy_version: 3 } };
        prop_assert_eq!(decode::<Control>(&encode(&c)).unwrap(), c);
    }

    /// Any byte string the decoder accepts re-encodes to exactly those bytes: no two encodings
    /// of one message, no ignored bytes.
    #[test]
    fn accepted_bytes_are_canonical(r in rollout(), pos in any::<prop::sample::Index>(), byte in any::<u8>()) {
        let mut bytes = encode(&r);
        let i = pos.index(bytes.len());
        bytes[i] = byte;
        if let Ok(m) = decode_any(&bytes) {
            prop_assert_eq!(m.encode(), bytes);
        }
    }
}

/// A short run of the campaign fuzzer (`valex_protocol::fuzz`; the recorded 10M-input run is
/// bench/results/fuzz.json): 1M mutated golden messages, each Ok and canonical or a
/// ProtocolError, never a panic, and every class of refusal reached, so the cases get past the
/// header. The digest is the Python suite's to compare (tests/test_protocol_fuzz.py).
#[test]
fn a_million_mutated_messages_give_no_finding() {
    let golden = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../tests/golden");
    let corpus = fuzz::load_corpus(&[&golden.join("rust"), &golden.join("py")]).unwrap();
    assert!(corpus.len() >= 10, "golden corpus missing: {} files", corpus.len());
    let report = fuzz::run(&corpus, 0x5eed, 0..1_000_000, |_, _| {});
    assert!(
        report.findings.is_empty(),
        "findings (rebuild with `--example fuzz -- --seed 24301 --show CASE`): {:?}",
        report.findings
    );
    for class in [
        "ok",
        "short_header",
        "bad_magic",
        "unsupported_version",
        "unknown_kind",
        "malformed",
        "shape",
        "non_finite",
        "invalid",
    ] {
        assert!(report.by_outcome.contains_key(class), "no {class} among {:?}", report.by_outcome);
    }
    assert!(report.by_mutator.len() == fuzz::MUTATORS.len(), "{:?}", report.by_mutator);
}

/// The fuzzer's harness itself finds what it must: a decoder that panics is reported, not
/// swallowed, and a mutated case is rebuilt identically from its number.
#[test]
fn the_fuzzer_reports_panics_and_rebuilds_cases() {
    let hook = std::panic::take_hook();
    std::panic::set_hook(Box::new(|_| {}));
    let caught = std::panic::catch_unwind(|| {
        fuzz::outcome_of(|_: &[u8]| -> Result<bool, ProtocolError> { panic!("boom") }, b"x")
    });
    std::panic::set_hook(hook);
    assert_eq!(caught.unwrap(), "panic");
    let corpus = vec![b"VALX\x01\x00\x01\x00abc".to_vec()];
    assert_eq!(fuzz::case(&corpus, 7, 42), fuzz::case(&corpus, 7, 42));
    assert_ne!(fuzz::case(&corpus, 7, 42).0, fuzz::case(&corpus, 7, 43).0);
}

#[test]
fn refusals_name_what_is_wrong() {
    let (_, hello) = &golden::samples()[0];
    let good = hello.encode();

    // A version-2 peer's message (before Hello gained `obs_layout`) is refused, naming both.
    let mut v2 = good.clone();
    v2[4] = 2;
    let e = decode_any(&v2).unwrap_err();
    assert_eq!(e, ProtocolError::UnsupportedVersion { found: 2, supported: 3 });
    assert!(e.to_string().contains("version 2") && e.to_string().contains("version 3"));

    assert!(matches!(decode::<Rollout>(&good), Err(ProtocolError::WrongKind { expected: "Rollout", found: "Hello" })));
    assert!(matches!(decode_with_limit::<Hello>(&good, 16), Err(ProtocolError::TooLarge { .. })));
    let mut trailing = good.clone();
    trailing.push(0);
    assert!(matches!(decode_any(&trailing), Err(ProtocolError::Malformed { .. })));

    let mut r = match &golden::samples()[1].1 {
        AnyMessage::Rollout(r) => r.clone(),
        _ => unreachable!(),
    };
    r.rewards[2] = f32::NAN;
    assert_eq!(decode::<Rollout>(&encode(&r)), Err(ProtocolError::NonFinite { field: "rewards", index: 2 }));
    r.rewards[2] = 0.0;
    r.final_obs.pop();
    assert!(matches!(decode::<Rollout>(&encode(&r)), Err(ProtocolError::Shape { field: "final_obs", .. })));
    r.final_obs.push(0.0);
    r.terminated[0] = 2;
    assert!(matches!(decode::<Rollout>(&encode(&r)), Err(ProtocolError::Invalid { field: "terminated", .. })));
}

#[test]
fn a_hello_layout_must_parse_fill_obs_dim_and_stay_bounded() {
    let AnyMessage::Hello(mut h) = golden::samples()[0].1.clone() else { unreachable!() };
    h.obs_dim = 8;
    h.obs_layout = "achieved_goal:2,desired_goal:2,observation:4".into();
    assert_eq!(decode::<Hello>(&encode(&h)), Ok(h.clone()));
    let invalid = |h: &Hello| match decode::<Hello>(&encode(h)) {
        Err(ProtocolError::Invalid { field: "obs_layout", reason }) => reason,
        other => panic!("{:?}: {other:?}", h.obs_layout),
    };
    h.obs_dim = 9;
    assert!(invalid(&h).contains("fill 8 values, obs_dim is 9"));
    h.obs_layout = "observation:9x".into();
    assert!(invalid(&h).contains("not dims joined by 'x'"));
    h.obs_layout = format!("a:{}", "1x".repeat(MAX_LAYOUT_LEN / 2)) + "9";
    assert!(invalid(&h).contains("exceed"));
}
