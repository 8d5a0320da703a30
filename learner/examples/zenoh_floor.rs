//! zenoh's bare publication round trip with Rust at both ends, for bench/perf/env_server_rtt.py: what
//! the env server's fast path would cost with no Python anywhere (`rust_zenoh_pubsub_floor_p50_us`).
//!
//! `zenoh_floor echo ENDPOINT` listens and answers each 64-byte publication on `bench/ping` with
//! one on `bench/pong` from the subscriber's callback (as `valex serve-env` does); `zenoh_floor ping
//! ENDPOINT STEPS` publishes and waits for each answer by a blocking receive on its own thread (as
//! `EnvClient` does), then prints one JSON line of round trips in µs after a warm-up of 200.

use std::time::{Duration, Instant};

use anyhow::{anyhow, bail, Context, Result};
use valex_learner::net::transport::{self, TransportConfig};
use zenoh::qos::CongestionControl;
use zenoh::Wait;

const WARMUP: usize = 200;

#[tokio::main]
async fn main() -> Result<()> {
    let args: Vec<String> = std::env::args().collect();
    let (echo, endpoint, steps) = match &args[..] {
        [_, mode, e] if mode == "echo" => (true, e.clone(), 0),
        [_, mode, e, s] if mode == "ping" => (false, e.clone(), s.parse().context("STEPS")?),
        _ => bail!("usage: zenoh_floor echo ENDPOINT | zenoh_floor ping ENDPOINT STEPS"),
    };
    let net = TransportConfig {
        mode: if echo { "router" } else { "client" }.into(),
        listen: if echo { vec![endpoint.clone()] } else { vec![] },
        connect: if echo { vec![] } else { vec![endpoint] },
        zenoh_config: None,
    };
    let session = transport::open(&net).await?;
    let (out, inbox) = if echo { ("bench/pong", "bench/ping") } else { ("bench/ping", "bench/pong") };
    let publisher = session
        .declare_publisher(out)
        .congestion_control(CongestionControl::Block)
        .express(true)
        .await
        .map_err(|e| anyhow!("declaring {out}: {e}"))?;
    if echo {
        let _sub = session
            .declare_subscriber(inbox)
            .callback(move |_| {
                if let Err(e) = publisher.put(vec![b'x'; 64]).wait() {
                    eprintln!("zenoh_floor echo: {e}");
                }
            })
            .await
            .map_err(|e| anyhow!("subscribing to {inbox}: {e}"))?;
        println!("ready");
        return std::future::pending().await; // answers until killed
    }
    let sub = session.declare_subscriber(inbox).await.map_err(|e| anyhow!("subscribing to {inbox}: {e}"))?;
    let mut rtt_us = Vec::with_capacity(steps);
    for i in 0..steps + WARMUP {
        if i == WARMUP {
            // Answers that came after their warm-up wait timed out.
            while sub.try_recv().map_err(|e| anyhow!("receiving on {inbox}: {e}"))?.is_some() {}
        }
        let t = Instant::now();
        publisher.put(vec![b'y'; 64]).wait().map_err(|e| anyhow!("publishing on {out}: {e}"))?;
        // The echo's subscription may not have reached this session yet: the warm-up's first
        // publications can go unanswered, so wait a bounded time and publish again.
        match sub.recv_timeout(Duration::from_millis(if i < WARMUP { 200 } else { 5000 })) {
            Ok(Some(_)) => {}
            Ok(None) if i < WARMUP => continue,
            Ok(None) => bail!("no answer on {inbox} within 5 s"),
            Err(e) => bail!("receiving on {inbox}: {e}"),
        }
        if i >= WARMUP {
            rtt_us.push(t.elapsed().as_secs_f64() * 1e6);
        }
    }
    println!("{}", serde_json::json!({ "rtt_us": rtt_us }));
    Ok(())
}
