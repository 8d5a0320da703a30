//! The Rust side's golden messages. `cargo run -p valex-protocol --example golden` writes them to
//! `tests/golden/rust/` (`<name>.bin` + `<name>.json`); both test suites check the files are
//! current and that the other language decodes them to the same values and re-encodes the same
//! bytes. Values are dyadic rationals so that JSON round-trips them exactly in both languages.

use crate::{
    Activation, AnyMessage, Command, Control, Dense, Dtype, EnvErrorCode, EnvReply, EnvRequest, EnvSpec, EpisodeStats,
    Hello, Method, ObsNorm, PolicyParams, Rollout, RolloutPlan, Space, Weights,
};

/// Deterministic dyadic values: `seed`-dependent multiples of 1/64 in [-4, 4).
fn values(n: usize, seed: u32) -> Vec<f32> {
    (0..n as u32).map(|i| ((i.wrapping_mul(37).wrapping_add(seed * 11)) % 512) as f32 / 64.0 - 4.0).collect()
}

fn policy(obs: u32, hidden: u32, act: u32, seed: u32) -> PolicyParams {
    let dense = |i: u32, o: u32, activation: Activation, s: u32| Dense {
        in_dim: i,
        out_dim: o,
        activation,
        weight: values((i * o) as usize, s),
        bias: values(o as usize, s + 1),
    };
    PolicyParams {
        layers: vec![dense(obs, hidden, Activation::Tanh, seed), dense(hidden, act, Activation::Identity, seed + 2)],
        log_std: values(act as usize, seed + 4).iter().map(|v| v / 8.0).collect(),
    }
}

fn weights(method: Method) -> Weights {
    let (obs, act) = (4, 2);
    Weights {
        version: 42,
        method,
        lambda: 0.5,
        segment: 4,
        obs_dim: obs,
        act_dim: act,
        act_low: vec![-1.0, -2.0],
        act_high: vec![1.0, 2.0],
        obs_norm: ObsNorm { mean: values(4, 9), var: vec![1.0, 0.25, 4.0, 0.5], eps: 1e-8, clip: 10.0 },
        plan: RolloutPlan { steps_per_chunk: 128, sync: method != Method::M3 },
        exploit: policy(obs, 3, act, 1),
        explore: (method != Method::M1).then(|| policy(obs, 3, act, 20)),
    }
}

/// Every message kind, with optional fields both present and absent.
pub fn samples() -> Vec<(&'static str, AnyMessage)> {
    let (t, k, d, a) = (3u32, 2u32, 4u32, 2u32);
    let steps = (t * k) as usize;
    // Env 1 terminates at t = 0, env 0 is truncated at t = 2: two rows of final_obs.
    let terminated = vec![0, 1, 0, 0, 0, 0];
    let truncated = vec![0, 0, 0, 0, 1, 0];
    vec![
        (
            "hello",
            AnyMessage::Hello(Hello {
                actor_id: "actor-0".into(),
                env_id: "Hopper-v5".into(),
                num_envs: 2,
                obs_dim: 11,
                obs_layout: String::new(),
                act_dim: 3,
                act_low: vec![-1.0; 3],
                act_high: vec![1.0; 3],
                seed: 1234567890123,
                host: "host-a".into(),
                pid: 4242,
                software: "valex 0.1.0 (rust golden)".into(),
            }),
        ),
        (
            "rollout",
            AnyMessage::Rollout(Rollout {
                actor_id: "actor-0".into(),
                policy_version: 7,
                chunk_seq: 3,
                t,
                k,
                obs_dim: d,
                act_dim: a,
                obs: values(((t + 1) * k * d) as usize, 2),
                actions: values(steps * a as usize, 3),
                behavior_logp: values(steps, 4),
                selected: vec![0, 1, 1, 0, 0, 1],
                kl: values(steps, 5).iter().map(|v| v.abs()).collect(),
                rewards: values(steps, 6),
                terminated,
                truncated,
                final_obs: values(2 * d as usize, 7),
            }),
        ),
        ("weights_m1", AnyMessage::Weights(weights(Method::M1))),
        ("weights_m2", AnyMessage::Weights(weights(Method::M2))),
        (
            "episode_train",
            AnyMessage::EpisodeStats(EpisodeStats {
                actor_id: "actor-0".into(),
                policy_version: 7,
                env_index: 1,
                episode_return: 1234.5,
                length: 1000,
                success: None,
                exploit_share: 0.75,
                eval_request: None,
            }),
        ),
        (
            "episode_eval",
            AnyMessage::EpisodeStats(EpisodeStats {
                actor_id: "actor-1".into(),
                policy_version: 9,
                env_index: 0,
                episode_return: -0.5,
                length: 75,
                success: Some(true),
                exploit_share: 1.0,
                eval_request: Some(3),
            }),
        ),
        ("control_stop", AnyMessage::Control(Control { target: None, command: Command::Stop })),
        (
            "control_eval",
            AnyMessage::Control(Control {
                target: Some("actor-1".into()),
                command: Command::Evaluate { request_id: 3, episodes: 10, policy_version: 9 },
            }),
        ),
        (
            "control_reject",
            AnyMessage::Control(Control {
                target: Some("actor-2".into()),
                command: Command::Reject { reason: "obs_dim 11 differs from the run's 17".into() },
            }),
        ),
        (
            "control_resync",
            AnyMessage::Control(Control {
                target: Some("actor-0".into()),
                command: Command::Resync { policy_version: 12 },
            }),
        ),
        ("env_open", AnyMessage::EnvRequest(EnvRequest::Open { client: "eval@host-a".into(), num_envs: 2 })),
        (
            "env_reset",
            AnyMessage::EnvRequest(EnvRequest::Reset {
                session: 0x0123_4567_89ab_cdef,
                seed: Some(7),
                mask: vec![1, 0],
                options: r#"{"difficulty":2}"#.into(),
            }),
        ),
        (
            "env_step",
            AnyMessage::EnvRequest(EnvRequest::Step { session: 0x0123_4567_89ab_cdef, actions: f64s(values(6, 8)) }),
        ),
        ("env_close", AnyMessage::EnvRequest(EnvRequest::Close { session: 0x0123_4567_89ab_cdef })),
        (
            "env_act",
            AnyMessage::EnvRequest(EnvRequest::Act {
                session: 0x0123_4567_89ab_cdef,
                seq: 41,
                reset: vec![0, 1],
                autoreset: true,
                actions: f64s(values(6, 11)),
            }),
        ),
        (
            "env_spec",
            AnyMessage::EnvReply(EnvReply::Spec(EnvSpec {
                session: 0x0123_4567_89ab_cdef,
                env_id: "Hopper-v5".into(),
                num_envs: 2,
                observation_space: Space::Box {
                    shape: vec![2, 2],
                    dtype: Dtype::Float64,
                    low: vec![-10.0, -1.5, 0.0, -(2f64.powi(100))],
                    high: vec![10.0, 1.5, 0.25, 2f64.powi(100)],
                },
                action_space: Space::Box {
                    shape: vec![3],
                    dtype: Dtype::Float32,
                    low: vec![-1.0; 3],
                    high: vec![1.0; 3],
                },
                max_episode_steps: Some(1000),
                server: "hopper on host-a (pid 4242)".into(),
                obs_layout: "a:3,b:".into(),
            })),
        ),
        (
            "env_spec_discrete",
            AnyMessage::EnvReply(EnvReply::Spec(EnvSpec {
                session: 1,
                env_id: "CartPole-v1".into(),
                num_envs: 1,
                observation_space: Space::Discrete { n: 16, start: -3 },
                action_space: Space::Discrete { n: 2, start: 0 },
                max_episode_steps: None,
                server: "cart on host-b (pid 1)".into(),
                obs_layout: String::new(),
            })),
        ),
        (
            "env_reset_reply",
            AnyMessage::EnvReply(EnvReply::Reset {
                num_envs: 2,
                obs_size: 3,
                obs: f64s(values(6, 9)),
                infos: vec![r#"{"is_success":false}"#.into(), "{}".into()],
            }),
        ),
        (
            "env_step_reply",
            AnyMessage::EnvReply(EnvReply::Step {
                num_envs: 2,
                obs_size: 3,
                obs: f64s(values(6, 10)),
                rewards: vec![1.25, -0.5],
                terminated: vec![0, 1],
                truncated: vec![0, 0],
                infos: vec!["{}".into(), r#"{"is_success":true,"outcome":"success"}"#.into()],
            }),
        ),
        ("env_closed", AnyMessage::EnvReply(EnvReply::Closed)),
        (
            "env_acted",
            AnyMessage::EnvReply(EnvReply::Acted {
                seq: 41,
                num_envs: 2,
                obs_size: 3,
                obs: f64s(values(6, 12)),
                rewards: vec![0.0, -2.75],
                terminated: vec![0, 0],
                truncated: vec![0, 1],
                infos: vec![r#"{"reset":true}"#.into(), r#"{"TimeLimit.truncated":true}"#.into()],
                final_obs: vec![0.5, -1.0, 0.125],
            }),
        ),
        (
            "env_error",
            AnyMessage::EnvReply(EnvReply::Error {
                code: EnvErrorCode::NotReset,
                message: "env 1 ended: reset it first".into(),
            }),
        ),
    ]
}

fn f64s(v: Vec<f32>) -> Vec<f64> {
    v.into_iter().map(f64::from).collect()
}
