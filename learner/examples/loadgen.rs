//! Load generator for `valex-learner ingest` (bench/perf/ingest.py): `--actors` actors each send a
//! Hello (again every second), and valid Rollout chunks of T × K steps as fast as zenoh takes them; with
//! `--invalid-share`, that share of the messages are invalid ones from a separate sender
//! `bad-0`, cycling through every kind of fault. Messages are encoded once and re-sent (the
//! learner decodes every copy). Prints one JSON object: what was sent, by kind.
//!
//!     cargo run --release -p valex-learner --example loadgen -- --connect tcp/127.0.0.1:7447 --seconds 10

use std::collections::BTreeMap;
use std::time::{Duration, Instant};

#[path = "support/chunks.rs"]
mod chunks;

use anyhow::{anyhow, Result};
use clap::Parser;
use serde_json::json;
use valex_learner::config::TransportConfig;
use valex_learner::net::transport;
use valex_protocol::{encode, keys, Hello, Rollout, DEFAULT_MAX_PAYLOAD, HEADER_LEN, PROTOCOL_VERSION};
use zenoh::bytes::ZBytes;

#[derive(Parser)]
struct Args {
    /// The learner's endpoint.
    #[arg(long)]
    connect: String,
    #[arg(long, default_value = "ingest")]
    run: String,
    #[arg(long, default_value_t = 10.0)]
    seconds: f64,
    #[arg(long, default_value_t = 1)]
    actors: usize,
    /// Steps per env per chunk.
    #[arg(long, default_value_t = 256)]
    t: u32,
    /// Envs per actor.
    #[arg(long, default_value_t = 8)]
    k: u32,
    #[arg(long, default_value_t = 11)]
    obs_dim: u32,
    #[arg(long, default_value_t = 3)]
    act_dim: u32,
    /// Share of messages that are invalid (0 to 1).
    #[arg(long, default_value_t = 0.0)]
    invalid_share: f64,
    /// Send one oversized (limit + 1 bytes) message per this many invalid ones (0: none).
    #[arg(long, default_value_t = 1000)]
    oversized_every: u64,
}

fn hello(actor: &str, a: &Args) -> Hello {
    chunks::hello(actor, "Loadgen-v0", "loadgen", a.k, a.obs_dim, a.act_dim)
}

/// A valid chunk of `actor` (support/chunks.rs) in this run's shape.
fn chunk(actor: &str, a: &Args) -> Rollout {
    chunks::chunk(actor, a.t, a.k, a.obs_dim, a.act_dim)
}

/// Every kind of bad input the learner must count and drop, each as (name, key actor, bytes).
fn invalid(a: &Args) -> Vec<(&'static str, String, Vec<u8>)> {
    let bad = "bad-0".to_string();
    let good = encode(&chunk(&bad, a));
    let mut garbage = vec![0u8; 1024];
    garbage.iter_mut().enumerate().for_each(|(i, b)| *b = (i as u32).wrapping_mul(2_654_435_761).to_le_bytes()[3]);
    let mut version = good.clone();
    version[4] = PROTOCOL_VERSION as u8 + 1;
    let mut nan = chunk(&bad, a);
    nan.rewards[7] = f32::NAN;
    let mut shape = chunk(&bad, a);
    shape.obs.pop();
    let mut spaces = chunk(&bad, a);
    spaces.obs_dim += 1;
    spaces.obs = vec![0.0; (a.t as usize + 1) * a.k as usize * spaces.obs_dim as usize];
    spaces.final_obs = vec![0.0; 2 * spaces.obs_dim as usize];
    let mut future = chunk(&bad, a);
    future.policy_version = 1 << 40;
    let mut flag = chunk(&bad, a);
    flag.selected[0] = 7;
    vec![
        ("garbage", bad.clone(), garbage),
        ("truncated", bad.clone(), good[..good.len() / 2].to_vec()),
        ("short_header", bad.clone(), good[..HEADER_LEN - 1].to_vec()),
        ("wrong_protocol_version", bad.clone(), version),
        ("nan", bad.clone(), encode(&nan)),
        ("wrong_shape", bad.clone(), encode(&shape)),
        ("bad_flag", bad.clone(), encode(&flag)),
        ("impersonation", "load-0".into(), good.clone()),
        ("wrong_spaces", bad.clone(), encode(&spaces)),
        ("future_policy_version", bad.clone(), encode(&future)),
    ]
}

#[tokio::main]
async fn main() -> Result<()> {
    let a = Args::parse();
    let cfg =
        TransportConfig { mode: "client".into(), listen: vec![], connect: vec![a.connect.clone()], zenoh_config: None };
    let session = transport::open(&cfg).await?;
    let rollout_key = |actor: &str| keys::rollout(&a.run, actor);
    let mut valid = Vec::new();
    let mut hellos = Vec::new();
    for actor in (0..a.actors).map(|i| format!("load-{i}")).chain(["bad-0".to_string()]) {
        let hello_pub = transport::reliable_publisher(&session, keys::hello(&a.run, &actor)).await?;
        hellos.push((hello_pub, ZBytes::from(encode(&hello(&actor, &a)))));
        if actor != "bad-0" {
            let publisher = transport::reliable_publisher(&session, rollout_key(&actor)).await?;
            valid.push((publisher, ZBytes::from(encode(&chunk(&actor, &a)))));
        }
    }
    let mut bad = Vec::new();
    for (name, actor, bytes) in invalid(&a) {
        bad.push((name, transport::reliable_publisher(&session, rollout_key(&actor)).await?, ZBytes::from(bytes)));
    }
    let oversized = ZBytes::from(vec![0u8; DEFAULT_MAX_PAYLOAD + 1]);
    let bad_pub = transport::reliable_publisher(&session, rollout_key("bad-0")).await?;

    let mut sent: BTreeMap<&str, u64> = BTreeMap::new();
    let (mut bytes, mut n, mut n_invalid) = (0u64, 0u64, 0u64);
    let started = Instant::now();
    let deadline = Duration::from_secs_f64(a.seconds);
    let mut next_hello = Duration::ZERO;
    while started.elapsed() < deadline {
        // Hello again every second, as an actor does until weights arrive.
        if started.elapsed() >= next_hello {
            for (p, b) in &hellos {
                p.put(b.clone()).await.map_err(|e| anyhow!("{e}"))?;
            }
            next_hello += Duration::from_secs(1);
        }
        n += 1;
        // Message n is invalid when the running share of invalid ones falls behind the target.
        let (name, publisher, payload) = if (n_invalid as f64) < a.invalid_share * n as f64 {
            n_invalid += 1;
            if a.oversized_every > 0 && n_invalid % a.oversized_every == 0 {
                ("oversized", &bad_pub, &oversized)
            } else {
                let (name, p, b) = &bad[n_invalid as usize % bad.len()];
                (*name, p, b)
            }
        } else {
            let (p, b) = &valid[n as usize % valid.len()];
            ("valid", p, b)
        };
        bytes += payload.len() as u64;
        *sent.entry(name).or_default() += 1;
        publisher.put(payload.clone()).await.map_err(|e| anyhow!("{e}"))?;
    }
    let seconds = started.elapsed().as_secs_f64();
    tokio::time::sleep(Duration::from_secs(1)).await; // let the last puts leave before closing
    let _ = session.close().await;
    let valid_transitions = sent.get("valid").copied().unwrap_or(0) * (a.t * a.k) as u64;
    println!(
        "{}",
        json!({
            "seconds": seconds, "sent": sent, "bytes": bytes, "valid_transitions": valid_transitions,
            "sent_transitions_per_s": valid_transitions as f64 / seconds, "sent_mb_per_s": bytes as f64 / seconds / 1e6,
            "chunk_bytes": valid[0].1.len(), "t": a.t, "k": a.k, "obs_dim": a.obs_dim, "act_dim": a.act_dim,
        })
    );
    Ok(())
}
