//! The environment server's messages: what validation accepts and refuses.

use valex_protocol::*;

fn spec(observation_space: Space) -> EnvReply {
    EnvReply::Spec(EnvSpec {
        session: 1,
        env_id: "Hopper-v5".into(),
        num_envs: 1,
        observation_space,
        action_space: Space::Box { shape: vec![3], dtype: Dtype::Float32, low: vec![-1.0; 3], high: vec![1.0; 3] },
        max_episode_steps: Some(1000),
        server: "s".into(),
        obs_layout: String::new(),
    })
}

fn roundtrip(m: &EnvReply) -> Result<EnvReply, ProtocolError> {
    decode::<EnvReply>(&encode(m))
}

#[test]
fn infinite_box_bounds_travel_but_nan_bounds_are_refused() {
    let inf = spec(Space::Box {
        shape: vec![2],
        dtype: Dtype::Float64,
        low: vec![f64::NEG_INFINITY; 2],
        high: vec![f64::INFINITY; 2],
    });
    assert_eq!(roundtrip(&inf).unwrap(), inf);
    let nan = spec(Space::Box { shape: vec![2], dtype: Dtype::Float64, low: vec![0.0, f64::NAN], high: vec![1.0; 2] });
    assert_eq!(roundtrip(&nan).unwrap_err(), ProtocolError::NonFinite { field: "space.low", index: 1 });
}

#[test]
fn bad_spaces_are_refused() {
    let bad = [
        Space::Box { shape: vec![2, 0], dtype: Dtype::Float32, low: vec![], high: vec![] },
        Space::Box { shape: vec![3], dtype: Dtype::Float32, low: vec![0.0; 2], high: vec![1.0; 3] },
        Space::Box { shape: vec![1], dtype: Dtype::Float32, low: vec![2.0], high: vec![1.0] },
        Space::Box { shape: vec![u32::MAX, u32::MAX], dtype: Dtype::Uint8, low: vec![], high: vec![] },
        Space::Discrete { n: 0, start: 0 },
    ];
    for s in bad {
        assert!(roundtrip(&spec(s.clone())).is_err(), "{s:?} accepted");
    }
}

#[test]
fn replies_must_agree_with_their_shape_fields() {
    let ok = EnvReply::Step {
        num_envs: 2,
        obs_size: 2,
        obs: vec![0.0; 4],
        rewards: vec![1.0, 2.0],
        terminated: vec![0, 1],
        truncated: vec![0, 0],
        infos: vec!["{}".into(), "{}".into()],
    };
    assert_eq!(roundtrip(&ok).unwrap(), ok);
    let mut short = ok.clone();
    if let EnvReply::Step { obs, .. } = &mut short {
        obs.pop();
    }
    assert_eq!(roundtrip(&short).unwrap_err(), ProtocolError::Shape { field: "obs", expected: 4, found: 3 });
    let mut nan = ok.clone();
    if let EnvReply::Step { rewards, .. } = &mut nan {
        rewards[1] = f64::NAN;
    }
    assert_eq!(roundtrip(&nan).unwrap_err(), ProtocolError::NonFinite { field: "rewards", index: 1 });
    let mut flag = ok;
    if let EnvReply::Step { truncated, .. } = &mut flag {
        truncated[0] = 2;
    }
    assert!(matches!(roundtrip(&flag).unwrap_err(), ProtocolError::Invalid { field: "truncated", .. }));
}

#[test]
fn requests_with_nan_actions_or_bad_masks_are_refused() {
    let step = EnvRequest::Step { session: 3, actions: vec![0.5, f64::INFINITY] };
    assert_eq!(
        decode::<EnvRequest>(&encode(&step)).unwrap_err(),
        ProtocolError::NonFinite { field: "actions", index: 1 }
    );
    let reset = EnvRequest::Reset { session: 3, seed: None, mask: vec![1, 3], options: String::new() };
    assert!(decode::<EnvRequest>(&encode(&reset)).is_err());
}

#[test]
fn acted_replies_hold_no_final_rows_or_one_per_ended_env() {
    let acted = |final_obs: Vec<f64>| EnvReply::Acted {
        seq: 4,
        num_envs: 2,
        obs_size: 2,
        obs: vec![0.0; 4],
        rewards: vec![1.0, 0.0],
        terminated: vec![1, 0],
        truncated: vec![0, 0],
        infos: vec!["{}".into(), "{}".into()],
        final_obs,
    };
    for ok in [vec![], vec![0.5, -0.5]] {
        assert_eq!(roundtrip(&acted(ok.clone())).unwrap(), acted(ok));
    }
    for bad in [vec![0.5; 4], vec![0.5; 3]] {
        assert!(matches!(roundtrip(&acted(bad)).unwrap_err(), ProtocolError::Invalid { field: "final_obs", .. }));
    }
    assert_eq!(
        roundtrip(&acted(vec![0.5, f64::NAN])).unwrap_err(),
        ProtocolError::NonFinite { field: "final_obs", index: 1 }
    );
    let act = EnvRequest::Act { session: 3, seq: 1, reset: vec![2, 0], autoreset: false, actions: vec![0.0; 2] };
    assert!(matches!(decode::<EnvRequest>(&encode(&act)).unwrap_err(), ProtocolError::Invalid { field: "reset", .. }));
}

#[test]
fn a_spec_layout_must_fill_the_observation_space() {
    let obs = Space::Box { shape: vec![2, 2], dtype: Dtype::Float32, low: vec![0.0; 4], high: vec![1.0; 4] };
    let EnvReply::Spec(mut s) = spec(obs) else { unreachable!() };
    s.obs_layout = "pos:2,vel:2".into();
    assert_eq!(roundtrip(&EnvReply::Spec(s.clone())).unwrap(), EnvReply::Spec(s.clone()));
    s.obs_layout = "pos:2,vel:3".into();
    assert!(matches!(
        roundtrip(&EnvReply::Spec(s)),
        Err(ProtocolError::Invalid { field: "obs_layout", reason }) if reason.contains("fill 5 values, obs_dim is 4")
    ));
}
