//! Shared by the load examples (loadgen.rs, flooder.rs): a Hello and a well-formed Rollout to send
//! as they are or to spoil. Included with `#[path]`; not an example of its own.

use valex_protocol::{Hello, Rollout};

/// A valid chunk of `actor`, T × K steps of policy version 0 with two episode ends, values
/// varying so nothing is constant.
pub fn chunk(actor: &str, t: u32, k: u32, obs_dim: u32, act_dim: u32) -> Rollout {
    let (tu, ku, d, n) = (t as usize, k as usize, obs_dim as usize, (t * k) as usize);
    let f = |len: usize, s: f32| -> Vec<f32> { (0..len).map(|i| (i as f32 * 0.37 + s).sin()).collect() };
    let mut terminated = vec![0u8; n];
    let mut truncated = vec![0u8; n];
    terminated[n / 3] = 1;
    truncated[n - 1] = 1;
    Rollout {
        actor_id: actor.into(),
        policy_version: 0,
        chunk_seq: 0,
        t,
        k,
        obs_dim,
        act_dim,
        obs: f((tu + 1) * ku * d, 0.1),
        actions: f(n * act_dim as usize, 0.2),
        behavior_logp: f(n, 0.3),
        selected: vec![0; n],
        kl: f(n, 0.4).iter().map(|x| x.abs()).collect(),
        rewards: f(n, 0.5),
        terminated,
        truncated,
        final_obs: f(2 * d, 0.6),
    }
}

/// An actor's Hello for K envs of these spaces (actions in [-1, 1]); `who` names the program.
pub fn hello(actor: &str, env_id: &str, who: &str, k: u32, obs_dim: u32, act_dim: u32) -> Hello {
    Hello {
        actor_id: actor.into(),
        env_id: env_id.into(),
        num_envs: k,
        obs_dim,
        obs_layout: String::new(),
        act_dim,
        act_low: vec![-1.0; act_dim as usize],
        act_high: vec![1.0; act_dim as usize],
        seed: 0,
        host: who.into(),
        pid: std::process::id(),
        software: who.into(),
    }
}
