//! Weights-broadcast latency through a router (bench/perf/broadcast.py, issue 18 item 6).
//!
//! `publish` puts the real `Weights` message of a preset (Hopper-v5 M2 by default: obs 11, act 3,
//! hidden [64, 64], πi and πe, as `configs/hopper-m2.toml` gives) as the learner does — a client
//! session with a reliable (blocking) publisher on `valex/<run>/weights` — and logs
//! `<version> <unix time>` per publication, stamped with the wall clock just before the put, as
//! the learner's `valex_learner::broadcast` debug line is. Version 0 is a warm-up, repeated until
//! `--go-file` exists (bench/perf/broadcast.py creates it once every receiver has logged one); then
//! versions 1..=N, one every `--interval-ms`.
//!
//! `receive` opens one zenoh session per `--name` (each with `<config-dir>/<name>.json5`, an actor
//! certificate) in one process, subscribes each to the weights key and logs
//! `<name> <version> <unix time> <bytes>` per sample, stamped first thing in zenoh's callback; a
//! writer thread decodes every sample as `Weights` afterwards (counting failures) so decoding does
//! not delay the next session's stamp. Exits when every session has seen `--last`, after
//! `--timeout` s, or on SIGINT/SIGTERM, printing a JSON summary.
//!
//! `size` prints the payload size of the message `publish` sends.
//!
//! Depends only on zenoh and valex-protocol: no learner modules.

use std::collections::BTreeMap;
use std::io::Write;
use std::path::PathBuf;
use std::sync::{mpsc, Arc, Mutex};
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

use anyhow::{anyhow, bail, Context, Result};
use clap::{Parser, Subcommand};
use serde_json::json;
use tokio::signal::unix::{signal, SignalKind};
use valex_protocol::{decode, encode, keys, Activation, Dense, Method, ObsNorm, PolicyParams, RolloutPlan, Weights};
use zenoh::qos::CongestionControl;

#[derive(Parser)]
struct Args {
    #[command(subcommand)]
    cmd: Cmd,
}

/// The message's shape: defaults are configs/hopper-m2.toml on Hopper-v5.
#[derive(clap::Args, Clone)]
struct Shape {
    #[arg(long, default_value_t = 11)]
    obs_dim: u32,
    #[arg(long, default_value_t = 3)]
    act_dim: u32,
    /// Hidden layer widths of both policies (ppo.hidden).
    #[arg(long, value_delimiter = ',', default_value = "64,64")]
    hidden: Vec<u32>,
    /// m1 (πi only) or m2 (πi and πe).
    #[arg(long, default_value = "m2")]
    method: String,
    /// steps_per_chunk of the plan (batch 2048 over one actor of one env).
    #[arg(long, default_value_t = 2048)]
    steps_per_chunk: u32,
}

#[derive(clap::Args)]
struct Net {
    /// The router's endpoint, e.g. tls/10.77.0.1:7447.
    #[arg(long)]
    connect: String,
    #[arg(long)]
    run: String,
}

#[derive(Subcommand)]
enum Cmd {
    /// Publish versions 0 (warm-up, until --go-file exists) and 1..=N.
    Publish {
        #[command(flatten)]
        net: Net,
        #[command(flatten)]
        shape: Shape,
        /// zenoh JSON5 client config (deploy/zenoh/make-config.py client, the learner's certificate).
        #[arg(long)]
        zenoh_config: PathBuf,
        #[arg(long, default_value_t = 100)]
        versions: u64,
        /// Pause between two publications (pacing: latency, not queueing).
        #[arg(long, default_value_t = 30.0)]
        interval_ms: f64,
        /// Pause between two warm-up (version 0) publications.
        #[arg(long, default_value_t = 200.0)]
        warmup_interval_ms: f64,
        /// Measured publications start once this file exists.
        #[arg(long)]
        go_file: PathBuf,
        /// Give up when --go-file has not appeared within this many seconds.
        #[arg(long, default_value_t = 120.0)]
        ready_timeout: f64,
        /// Where to write `<version> <unix time>` per publication.
        #[arg(long)]
        stamps: PathBuf,
    },
    /// Receive on one session per --name, logging each arrival.
    Receive {
        #[command(flatten)]
        net: Net,
        /// Folder of `<name>.json5` client configs.
        #[arg(long)]
        config_dir: PathBuf,
        /// Certificate names (actor ids), one session each.
        #[arg(long, value_delimiter = ',', required = true)]
        names: Vec<String>,
        /// Exit once every session has received this version.
        #[arg(long)]
        last: u64,
        #[arg(long, default_value_t = 300.0)]
        timeout: f64,
        /// Where to write `<name> <version> <unix time> <bytes>` per arrival.
        #[arg(long)]
        out: PathBuf,
    },
    /// Print the payload size of the message `publish` sends, as JSON.
    Size {
        #[command(flatten)]
        shape: Shape,
    },
}

fn unix_now() -> f64 {
    SystemTime::now().duration_since(UNIX_EPOCH).unwrap_or_default().as_secs_f64()
}

/// A policy as the learner ships one (ppo.rs: tanh hidden layers, identity head, log σ per
/// action), its values deterministic but not constant so the bytes look like trained weights.
fn policy(shape: &Shape, salt: f32) -> PolicyParams {
    let sizes: Vec<u32> = [&[shape.obs_dim][..], &shape.hidden, &[shape.act_dim]].concat();
    let f = |len: usize, s: f32| -> Vec<f32> { (0..len).map(|i| 0.1 * (i as f32 * 0.731 + s).sin()).collect() };
    let layers = sizes
        .windows(2)
        .enumerate()
        .map(|(l, io)| Dense {
            in_dim: io[0],
            out_dim: io[1],
            activation: if l + 2 == sizes.len() { Activation::Identity } else { Activation::Tanh },
            weight: f((io[0] * io[1]) as usize, salt + l as f32),
            bias: f(io[1] as usize, salt - l as f32),
        })
        .collect();
    PolicyParams { layers, log_std: vec![-0.5; shape.act_dim as usize] }
}

fn weights(shape: &Shape, version: u64) -> Result<Weights> {
    let method = match shape.method.to_ascii_lowercase().as_str() {
        "m1" => Method::M1,
        "m2" => Method::M2,
        "m3" => Method::M3,
        m => bail!("--method {m:?}: expected m1, m2 or m3"),
    };
    let d = shape.obs_dim as usize;
    Ok(Weights {
        version,
        method,
        lambda: 0.03,
        segment: 1,
        obs_dim: shape.obs_dim,
        act_dim: shape.act_dim,
        act_low: vec![-1.0; shape.act_dim as usize],
        act_high: vec![1.0; shape.act_dim as usize],
        obs_norm: ObsNorm { mean: (0..d).map(|i| i as f32 * 0.01).collect(), var: vec![1.5; d], eps: 1e-8, clip: 10.0 },
        plan: RolloutPlan { steps_per_chunk: shape.steps_per_chunk, sync: true },
        exploit: policy(shape, 0.1),
        explore: (method != Method::M1).then(|| policy(shape, 0.7)),
    })
}

/// A client session as the learner opens one (transport.rs): the file's TLS settings, explicit
/// endpoint, no multicast scouting.
async fn open(config: &PathBuf, connect: &str) -> Result<zenoh::Session> {
    let mut c = zenoh::Config::from_file(config)
        .map_err(|e| anyhow!("{e}"))
        .with_context(|| format!("reading {}", config.display()))?;
    for (k, v) in [
        ("mode", "\"client\"".to_string()),
        ("scouting/multicast/enabled", "false".into()),
        ("connect/endpoints", serde_json::to_string(&[connect])?),
        ("transport/link/rx/max_message_size", ((64usize << 20) + (64 << 10)).to_string()),
    ] {
        c.insert_json5(k, &v).map_err(|e| anyhow!("zenoh config {k} = {v}: {e}"))?;
    }
    zenoh::open(c)
        .await
        .map_err(|e| anyhow!("{e}"))
        .with_context(|| format!("opening a session to {connect} with {}", config.display()))
}

// One argument per `publish` flag: the subcommand hands them over as parsed.
#[allow(clippy::too_many_arguments)]
async fn publish(
    net: Net,
    shape: Shape,
    zenoh_config: PathBuf,
    versions: u64,
    interval: Duration,
    warmup_interval: Duration,
    go_file: PathBuf,
    ready_timeout: Duration,
    stamps: PathBuf,
) -> Result<()> {
    let session = open(&zenoh_config, &net.connect).await?;
    let key = keys::weights(&net.run);
    let publisher = session
        .declare_publisher(key.clone())
        .congestion_control(CongestionControl::Block)
        .await
        .map_err(|e| anyhow!("declaring publisher {key}: {e}"))?;
    let mut out = std::io::BufWriter::new(
        std::fs::File::create(&stamps).with_context(|| format!("creating {}", stamps.display()))?,
    );
    let bytes = encode(&weights(&shape, 0)?).len();
    eprintln!("publish: {bytes}-byte Weights on {key}; warm-up until {} exists", go_file.display());
    let started = Instant::now();
    let mut warmups = 0u64;
    while !go_file.exists() {
        if started.elapsed() > ready_timeout {
            bail!("{} did not appear within {ready_timeout:?} ({warmups} warm-up publications): are the receivers subscribed?", go_file.display());
        }
        let payload = encode(&weights(&shape, 0)?);
        let t = unix_now();
        publisher.put(payload).await.map_err(|e| anyhow!("put: {e}"))?;
        writeln!(out, "0 {t:.6}")?;
        out.flush()?;
        warmups += 1;
        tokio::time::sleep(warmup_interval).await;
    }
    eprintln!("publish: go after {warmups} warm-ups; {versions} versions every {interval:?}");
    let mut next = Instant::now();
    for v in 1..=versions {
        // Encoded per version, as the learner does after every update.
        let payload = encode(&weights(&shape, v)?);
        let t = unix_now();
        publisher.put(payload).await.map_err(|e| anyhow!("put: {e}"))?;
        writeln!(out, "{v} {t:.6}")?;
        if v % 25 == 0 {
            out.flush()?;
            eprintln!("publish: v{v}/{versions}");
        }
        next += interval;
        tokio::time::sleep_until(next.into()).await;
    }
    out.flush()?;
    tokio::time::sleep(Duration::from_millis(500)).await; // let the last put leave
    println!("{}", json!({ "payload_bytes": bytes, "versions": versions, "warmups": warmups }));
    session.close().await.map_err(|e| anyhow!("{e}"))
}

/// What a callback hands the writer thread: session index, version, stamp, payload.
type Arrival = (usize, u64, f64, zenoh::bytes::ZBytes);

async fn receive(
    net: Net,
    config_dir: PathBuf,
    names: Vec<String>,
    last: u64,
    timeout: Duration,
    out: PathBuf,
) -> Result<()> {
    let mut interrupt = signal(SignalKind::interrupt())?;
    let mut terminate = signal(SignalKind::terminate())?;
    let key = keys::weights(&net.run);
    let (tx, rx) = mpsc::channel::<Arrival>();
    // Sessions that have seen `last`: the main task waits for all of them.
    let done = Arc::new(Mutex::new(vec![false; names.len()]));
    let (finished_tx, mut finished_rx) = tokio::sync::mpsc::unbounded_channel::<()>();
    let file = std::fs::File::create(&out).with_context(|| format!("creating {}", out.display()))?;
    let names_w = names.clone();
    let writer = std::thread::spawn(move || -> (BTreeMap<String, u64>, u64) {
        let mut w = std::io::BufWriter::new(file);
        let mut received: BTreeMap<String, u64> = BTreeMap::new();
        let mut undecodable = 0u64;
        let mut write = |(i, v, t, p): Arrival, w: &mut std::io::BufWriter<std::fs::File>| {
            let bytes = p.to_bytes();
            if decode::<Weights>(&bytes).is_err() {
                undecodable += 1;
            }
            *received.entry(names_w[i].clone()).or_default() += 1;
            let _ = writeln!(w, "{} {v} {t:.6} {}", names_w[i], bytes.len());
        };
        while let Ok(a) = rx.recv() {
            write(a, &mut w);
            while let Ok(a) = rx.try_recv() {
                write(a, &mut w);
            }
            let _ = w.flush(); // idle: bench/perf/broadcast.py reads the warm-up arrivals as they come
        }
        let _ = w.flush();
        (received, undecodable)
    });
    let mut sessions = Vec::new();
    let mut subscribers = Vec::new();
    for (i, name) in names.iter().enumerate() {
        let session = open(&config_dir.join(format!("{name}.json5")), &net.connect).await?;
        let (tx, done, finished) = (tx.clone(), done.clone(), finished_tx.clone());
        let sub = session
            .declare_subscriber(key.clone())
            .callback(move |s: zenoh::sample::Sample| {
                let t = unix_now();
                let p = s.payload();
                let mut head = [0u8; 16];
                let v = if p.len() >= 16 && std::io::Read::read_exact(&mut p.reader(), &mut head).is_ok() {
                    u64::from_le_bytes(head[8..16].try_into().expect("8 bytes"))
                } else {
                    u64::MAX
                };
                if v != u64::MAX && v >= last {
                    let mut d = done.lock().expect("done lock");
                    if !d[i] {
                        d[i] = true;
                        if d.iter().all(|&x| x) {
                            let _ = finished.send(());
                        }
                    }
                }
                let _ = tx.send((i, v, t, p.clone()));
            })
            .await
            .map_err(|e| anyhow!("subscribing {name} to {key}: {e}"))?;
        sessions.push(session);
        subscribers.push(sub);
    }
    drop(tx);
    eprintln!("receive: {} sessions subscribed to {key}", names.len());
    let reason = tokio::select! {
        _ = finished_rx.recv() => "all sessions saw the last version",
        _ = tokio::time::sleep(timeout) => "timeout",
        _ = interrupt.recv() => "SIGINT",
        _ = terminate.recv() => "SIGTERM",
    };
    drop(subscribers);
    for s in sessions {
        let _ = s.close().await;
    }
    let (received, undecodable) = writer.join().map_err(|_| anyhow!("writer thread panicked"))?;
    println!(
        "{}",
        json!({ "exit": reason, "sessions": names.len(), "received": received, "undecodable": undecodable })
    );
    if reason == "timeout" {
        bail!("not every session received v{last} within {timeout:?}");
    }
    Ok(())
}

#[tokio::main]
async fn main() -> Result<()> {
    match Args::parse().cmd {
        Cmd::Publish {
            net,
            shape,
            zenoh_config,
            versions,
            interval_ms,
            warmup_interval_ms,
            go_file,
            ready_timeout,
            stamps,
        } => {
            publish(
                net,
                shape,
                zenoh_config,
                versions,
                Duration::from_secs_f64(interval_ms / 1e3),
                Duration::from_secs_f64(warmup_interval_ms / 1e3),
                go_file,
                Duration::from_secs_f64(ready_timeout),
                stamps,
            )
            .await
        }
        Cmd::Receive { net, config_dir, names, last, timeout, out } => {
            receive(net, config_dir, names, last, Duration::from_secs_f64(timeout), out).await
        }
        Cmd::Size { shape } => {
            let w = weights(&shape, 0)?;
            let params = |p: &PolicyParams| {
                p.layers.iter().map(|l| l.weight.len() + l.bias.len()).sum::<usize>() + p.log_std.len()
            };
            println!(
                "{}",
                json!({ "payload_bytes": encode(&w).len(), "exploit_params": params(&w.exploit),
                        "explore_params": w.explore.as_ref().map(params), "obs_dim": shape.obs_dim, "act_dim": shape.act_dim,
                        "hidden": shape.hidden, "method": shape.method })
            );
            Ok(())
        }
    }
}
