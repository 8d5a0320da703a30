//! `valex-learner ingest`: the run's ingest path without training, to measure what a learner
//! host can take in. The same subscribers, `accept`, bounded queue and chunk checks as a run
//! (the spaces come from the first Hello, chunks must be of version 0, i.e. of the weights a
//! fresh run publishes first); admitted chunks are counted and dropped instead of batched.
//! Prints one JSON line of counters per second on stdout (bench/perf/ingest.py reads them).

use std::sync::Arc;
use std::time::{Duration, Instant};

use anyhow::{Context, Result};
use serde_json::{json, Map, Value};
use valex_protocol::keys;

use crate::config::Mode;
use crate::config::TransportConfig;
use crate::net::admission::admit_chunk;
use crate::net::counters::Counters;
use crate::net::ingest::{self, Event};
use crate::net::transport;

/// How long to run, and for how long at first not to drain the queue (as during a long update),
/// so that a flood meets the queue's budget.
pub struct SinkArgs {
    pub duration: Duration,
    pub stall: Duration,
}

#[derive(Default)]
struct Tally {
    hellos: u64,
    episodes: u64,
    chunks: u64,
    transitions: u64,
}

pub async fn run(cfg: &TransportConfig, run: &str, args: SinkArgs) -> Result<()> {
    keys::check_name("run", run)?;
    let session = transport::open(cfg).await?;
    let counters = Arc::new(Counters::default());
    let ingest = ingest::start(&session, run, counters.clone(), ingest::QUEUE_BUDGET).await?;
    let started = Instant::now();
    let mut spaces = None;
    let mut tally = Tally::default();
    let mut next_report = Duration::from_secs(1);
    while started.elapsed() < args.duration {
        let until_report = next_report.saturating_sub(started.elapsed());
        let stalled = args.stall.saturating_sub(started.elapsed());
        if !stalled.is_zero() {
            tokio::time::sleep(until_report.min(stalled)).await;
        } else if let Ok(event) = tokio::time::timeout(until_report, ingest.queue.pop()).await {
            match event {
                Event::Hello(h) => {
                    tally.hellos += 1;
                    spaces.get_or_insert((h.obs_dim as usize, h.act_dim as usize));
                }
                Event::Episode(_) => tally.episodes += 1,
                Event::Alive { .. } | Event::Refused { .. } => {}
                Event::Rollout(r) => match spaces {
                    Some(s) if admit_chunk(&counters, s, 0, &r, Mode::Sync, 0) => {
                        tally.chunks += 1;
                        tally.transitions += r.t as u64 * r.k as u64;
                    }
                    Some(_) => {}
                    None => Counters::bump(&counters.refused, 1), // before any Hello: no spaces yet
                },
            }
        }
        if started.elapsed() >= next_report {
            report(started, &tally, &counters, &ingest)?;
            next_report += Duration::from_secs(1);
        }
    }
    report(started, &tally, &counters, &ingest)?;
    let _ = session.close().await;
    Ok(())
}

fn report(started: Instant, tally: &Tally, counters: &Counters, ingest: &ingest::Ingest) -> Result<()> {
    let mut row = Map::new();
    row.insert("t".into(), json!(started.elapsed().as_secs_f64()));
    row.insert("hellos".into(), json!(tally.hellos));
    row.insert("episodes".into(), json!(tally.episodes));
    row.insert("chunks".into(), json!(tally.chunks));
    row.insert("transitions".into(), json!(tally.transitions));
    ingest::metrics(counters, &ingest.queue, &mut row);
    let status = std::fs::read_to_string("/proc/self/status").context("reading /proc/self/status")?;
    for (field, key) in [("VmRSS:", "rss_mb"), ("VmHWM:", "peak_rss_mb")] {
        let kb = status
            .lines()
            .find_map(|l| l.strip_prefix(field))
            .and_then(|v| v.trim().trim_end_matches("kB").trim().parse::<f64>().ok());
        row.insert(key.into(), kb.map_or(Value::Null, |kb| json!(kb / 1024.0)));
    }
    println!("{}", Value::Object(row));
    Ok(())
}
