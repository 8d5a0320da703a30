//! Step round trips of a served env from the Rust client, for bench/perf/env_server_rtt.py:
//! `env_rtt ENDPOINT RUN NAME K STEPS [ZENOH_CONFIG]` prints one JSON line of per-step round trips in µs
//! (after a warm-up of 200 steps; envs that end are reset between steps, outside the timing). Each
//! action is computed from the observation the step before returned, as a policy's would be.

use std::time::{Duration, Instant};

use anyhow::{Context, Result};
use valex_learner::net::{remote_env::RemoteEnv, transport};

#[tokio::main]
async fn main() -> Result<()> {
    let args: Vec<String> = std::env::args().collect();
    let (endpoint, run, name, k, steps, config) = match &args[..] {
        [_, e, r, n, k, s] => (e, r, n, k, s, None),
        [_, e, r, n, k, s, c] => (e, r, n, k, s, Some(c.into())),
        _ => anyhow::bail!("usage: env_rtt ENDPOINT RUN NAME K STEPS [ZENOH_CONFIG]"),
    };
    let (k, steps): (u32, usize) = (k.parse().context("K")?, steps.parse().context("STEPS")?);
    let net = transport::TransportConfig {
        mode: "client".into(),
        listen: vec![],
        connect: vec![endpoint.clone()],
        zenoh_config: config,
    };
    let session = transport::open(&net).await?;
    let me = format!("env-rtt-{}", std::process::id());
    let mut env = RemoteEnv::open(session, run, name, &me, k, Duration::from_secs(10)).await?;
    let (obs_size, act_size) = (env.obs_size(), env.action_size());
    let mut actions = vec![0.0; env.num_envs() * act_size];
    let mut obs = env.reset(Some(0), &[]).await?;
    let mut rtt_us = Vec::with_capacity(steps);
    for i in 0..steps + 200 {
        let t = Instant::now();
        for (j, a) in actions.iter_mut().enumerate() {
            let (env_i, k) = (j / act_size, j % act_size);
            *a = obs[env_i * obs_size + k % obs_size].tanh();
        }
        let step = env.step(&actions).await?;
        if i >= 200 {
            rtt_us.push(t.elapsed().as_secs_f64() * 1e6);
        }
        obs = step.obs;
        let done: Vec<bool> = step.terminated.iter().zip(&step.truncated).map(|(a, b)| a | b).collect();
        if done.iter().any(|&d| d) {
            obs = env.reset(None, &done).await?;
        }
    }
    env.close().await?;
    println!("{}", serde_json::json!({ "rtt_us": rtt_us }));
    Ok(())
}
