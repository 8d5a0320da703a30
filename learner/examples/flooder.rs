//! An authenticated flooder (bench/ops/flood.py, issue 18 item 7): an insider with a valid actor
//! certificate, allowed by the ACL to put on its own rollout key only, publishes on that key as
//! fast as one client can — junk, oversized payloads (`DEFAULT_MAX_PAYLOAD` + 1) and well-formed
//! but wrong Rollouts — and never a chunk the learner could train on. It sends no Hello, so it
//! never joins the run.
//!
//! Every kind's expected learner counter is worked out here with the protocol crate, the way the
//! learner's ingest does (size limit, decode + validate, the key's actor): `ingest/invalid_<reason>`
//! for what ingest refuses, `ingest/refused` for decodable chunks the runner refuses (wrong
//! spaces, a version never published). Runs until `--seconds` pass or SIGINT/SIGTERM, printing a
//! progress line on stderr and the totals so far as JSON on stdout every `--progress-every` s, and
//! the final totals (with `stopped_by`) on stdout: what was sent, by kind and by expected counter.
//!
//!     cargo run --release -p valex-learner --example flooder -- --connect tls/10.77.0.2:7447 \
//!         --zenoh-config actor-9.json5 --run RUN --actor actor-9
//!
//! Depends only on zenoh and valex-protocol: no learner modules.

use std::collections::BTreeMap;
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

#[path = "support/chunks.rs"]
mod chunks;

use anyhow::{anyhow, Context, Result};
use clap::Parser;
use serde_json::json;
use tokio::signal::unix::{signal, SignalKind};
use valex_protocol::{decode, encode, keys, Rollout, DEFAULT_MAX_PAYLOAD, HEADER_LEN, PROTOCOL_VERSION};
use zenoh::{bytes::ZBytes, qos::CongestionControl};

#[derive(Parser)]
struct Args {
    /// The learner's (or router's) endpoint.
    #[arg(long)]
    connect: String,
    /// zenoh JSON5 client config with the flooder's certificate (deploy/zenoh/make-config.py client).
    #[arg(long)]
    zenoh_config: Option<PathBuf>,
    #[arg(long)]
    run: String,
    /// Our certificate's CN: we publish on valex/<run>/rollout/<actor>.
    #[arg(long, default_value = "actor-9")]
    actor: String,
    /// An honest actor's id, named inside the impersonation messages.
    #[arg(long, default_value = "actor-0")]
    victim: String,
    /// Stop after this many seconds (0: until SIGINT/SIGTERM).
    #[arg(long, default_value_t = 0.0)]
    seconds: f64,
    /// One oversized payload per this many messages (0: none).
    #[arg(long, default_value_t = 100)]
    oversized_every: u64,
    /// Shape of the junk chunks: the honest actors' (Hopper-v5, 2048 steps over 2 actors).
    #[arg(long, default_value_t = 1024)]
    t: u32,
    #[arg(long, default_value_t = 1)]
    k: u32,
    #[arg(long, default_value_t = 11)]
    obs_dim: u32,
    #[arg(long, default_value_t = 3)]
    act_dim: u32,
    #[arg(long, default_value_t = 2.0)]
    progress_every: f64,
}

/// A valid chunk of `actor` (support/chunks.rs) in this run's shape.
fn chunk(actor: &str, a: &Args) -> Rollout {
    chunks::chunk(actor, a.t, a.k, a.obs_dim, a.act_dim)
}

/// Every kind the flooder sends but the oversized one: (kind, payload).
fn kinds(a: &Args) -> Vec<(&'static str, Vec<u8>)> {
    let me = a.actor.as_str();
    let good = encode(&chunk(me, a));
    let mut garbage = vec![0u8; 1024];
    garbage.iter_mut().enumerate().for_each(|(i, b)| *b = (i as u32).wrapping_mul(2_654_435_761).to_le_bytes()[3]);
    let mut version = good.clone();
    version[4] = PROTOCOL_VERSION as u8 + 1;
    let mut kind = good.clone();
    kind[6] = 99;
    let hello = chunks::hello(me, "Hopper-v5", "flooder", a.k, a.obs_dim, a.act_dim);
    let mut nan = chunk(me, a);
    nan.rewards[7] = f32::NAN;
    let mut shape = chunk(me, a);
    shape.obs.pop();
    let mut flag = chunk(me, a);
    flag.selected[0] = 7;
    let mut spaces = chunk(me, a);
    spaces.obs_dim += 1;
    spaces.obs = vec![0.0; (a.t as usize + 1) * a.k as usize * spaces.obs_dim as usize];
    spaces.final_obs = vec![0.0; 2 * spaces.obs_dim as usize];
    let mut future = chunk(me, a);
    future.policy_version = 1 << 40;
    vec![
        ("garbage", garbage),
        ("truncated", good[..good.len() / 2].to_vec()),
        ("short_header", good[..HEADER_LEN - 1].to_vec()),
        ("wrong_protocol_version", version),
        ("unknown_kind", kind),
        ("hello_on_rollout_key", encode(&hello)),
        ("nan", encode(&nan)),
        ("wrong_shape", encode(&shape)),
        ("bad_flag", encode(&flag)),
        ("impersonation", encode(&chunk(&a.victim, a))),
        ("wrong_spaces", encode(&spaces)),
        ("future_policy_version", encode(&future)),
    ]
}

/// The learner counter a payload on `actor`'s rollout key ends in, as ingest.rs and the runner
/// decide it: `invalid_<reason>` when ingest refuses it, `refused` when it decodes (the runner
/// then refuses its spaces or its version: the flooder sends no trainable chunk).
fn expected_counter(actor: &str, payload: &[u8]) -> String {
    if payload.len() > DEFAULT_MAX_PAYLOAD {
        return "invalid_too_large".into();
    }
    match decode::<Rollout>(payload) {
        Err(e) => format!("invalid_{}", e.reason()),
        Ok(r) if r.actor_id != actor => "invalid_invalid".into(),
        Ok(_) => "refused".into(),
    }
}

#[tokio::main]
async fn main() -> Result<()> {
    let a = Args::parse();
    keys::check_name("actor", &a.actor)?;
    let mut config = match &a.zenoh_config {
        Some(p) => zenoh::Config::from_file(p)
            .map_err(|e| anyhow!("{e}"))
            .with_context(|| format!("reading {}", p.display()))?,
        None => zenoh::Config::default(),
    };
    for (k, v) in [
        ("mode", "\"client\"".to_string()),
        ("scouting/multicast/enabled", "false".into()),
        ("connect/endpoints", serde_json::to_string(&[&a.connect])?),
    ] {
        config.insert_json5(k, &v).map_err(|e| anyhow!("zenoh config {k} = {v}: {e}"))?;
    }
    // zenoh's own warnings and errors (a link closed after a put blocked too long) go to the log.
    zenoh::init_log_from_env_or("error");
    let session = zenoh::open(config)
        .await
        .map_err(|e| anyhow!("{e}"))
        .with_context(|| format!("connecting to {}", a.connect))?;
    let key = keys::rollout(&a.run, &a.actor);
    // Block, as an actor's rollout publisher does: as fast as the link takes them, none dropped here.
    let publisher = session
        .declare_publisher(key.clone())
        .congestion_control(CongestionControl::Block)
        .await
        .map_err(|e| anyhow!("declaring publisher {key}: {e}"))?;
    let mut payloads: Vec<(&str, String, ZBytes)> =
        kinds(&a).into_iter().map(|(kind, b)| (kind, expected_counter(&a.actor, &b), ZBytes::from(b))).collect();
    let oversized = vec![0u8; DEFAULT_MAX_PAYLOAD + 1];
    let oversized = ("oversized", expected_counter(&a.actor, &oversized), ZBytes::from(oversized));
    payloads.sort_by_key(|p| p.0);

    // A signal ends the loop between two puts, so every counted message was handed to zenoh whole.
    let stop: Arc<Mutex<Option<&'static str>>> = Arc::default();
    {
        let (mut int, mut term, stop) =
            (signal(SignalKind::interrupt())?, signal(SignalKind::terminate())?, stop.clone());
        tokio::spawn(async move {
            let why = tokio::select! { _ = int.recv() => "SIGINT", _ = term.recv() => "SIGTERM" };
            *stop.lock().expect("stop lock") = Some(why);
        });
    }
    let mut sent: BTreeMap<&str, u64> = BTreeMap::new();
    let mut by_counter: BTreeMap<String, u64> = BTreeMap::new();
    let (mut n, mut bytes) = (0u64, 0u64);
    let routed = Arc::new(AtomicBool::new(false));
    let listener = {
        let routed = routed.clone();
        publisher
            .matching_listener()
            .callback(move |m: zenoh::matching::MatchingStatus| routed.store(m.matching(), Ordering::Relaxed))
            .await
            .map_err(|e| anyhow!("matching listener on {key}: {e}"))?
    };
    let (mut was_routed, mut link_losses, mut put_errors, mut unrouted) = (false, 0u64, 0u64, Duration::ZERO);
    let started = Instant::now();
    // What was sent so far: `stopped_by` is None on the progress lines, set on the last one.
    macro_rules! totals {
        ($stopped_by:expr) => {{
            let seconds = started.elapsed().as_secs_f64();
            json!({ "stopped_by": $stopped_by, "seconds": seconds, "messages": n, "bytes": bytes,
                    "link_losses": link_losses, "unrouted_s": unrouted.as_secs_f64(), "put_errors": put_errors,
                    "msgs_per_s": n as f64 / seconds, "mb_per_s": bytes as f64 / seconds / 1e6,
                    "sent": &sent, "expected_counters": &by_counter, "key": &key })
        }};
    }
    let mut next_progress = Duration::from_secs_f64(a.progress_every);
    eprintln!("flooder: {} kinds on {key} via {}", payloads.len() + 1, a.connect);
    let stopped_by = loop {
        let (kind, counter, payload) = if a.oversized_every > 0 && n % a.oversized_every == a.oversized_every - 1 {
            &oversized
        } else {
            &payloads[(n as usize) % payloads.len()]
        };
        if let Some(why) = *stop.lock().expect("stop lock") {
            break why;
        }
        // Without a route to the learner's subscriber (the link is down: zenoh closes a link on
        // which a blocking put waited `wait_before_close`, 5 s, and the client reconnects), a
        // put goes nowhere at no cost: wait for the route instead of counting it as sent.
        if !routed.load(Ordering::Relaxed) {
            if was_routed {
                link_losses += 1;
                eprintln!("flooder: no route to a subscriber after {n} messages (link lost); waiting");
            }
            was_routed = false;
            let t = Instant::now();
            tokio::time::sleep(Duration::from_millis(5)).await;
            unrouted += t.elapsed();
            continue;
        }
        if !was_routed {
            eprintln!("flooder: routed to a subscriber ({:.1} s without one so far)", unrouted.as_secs_f64());
        }
        was_routed = true;
        if let Err(e) = publisher.put(payload.clone()).await {
            put_errors += 1;
            eprintln!("flooder: put failed: {e}");
            continue;
        }
        n += 1;
        bytes += payload.len() as u64;
        *sent.entry(kind).or_default() += 1;
        *by_counter.entry(counter.clone()).or_default() += 1;
        let elapsed = started.elapsed();
        if a.seconds > 0.0 && elapsed.as_secs_f64() >= a.seconds {
            break "seconds";
        }
        if elapsed >= next_progress {
            // The totals so far on stdout too: if the process dies (zenoh-link-tls corrupting its
            // TLS state under load, eclipse-zenoh/zenoh#2557), bench/ops/flood.py keeps the last ones.
            eprintln!("flooder: {n} messages, {:.1} MB in {:.1} s", bytes as f64 / 1e6, elapsed.as_secs_f64());
            println!("{}", totals!(None::<&str>));
            next_progress += Duration::from_secs_f64(a.progress_every);
        }
    };
    println!("{}", totals!(Some(stopped_by)));
    drop(listener);
    tokio::time::sleep(Duration::from_secs(1)).await; // let the last puts leave before closing
    let _ = session.close().await;
    Ok(())
}
