//! `valex-learner probe`: a transport self-check between this host and an actor host. It opens
//! the session exactly as `train` does, waits for one actor's Hello and Rollout, and answers with
//! the Rollout re-encoded (echo) and a Weights message derived from both, published and served
//! from the weights queryable. `valex probe` is the actor side; see the README.

use std::time::Duration;

use anyhow::{bail, Context, Result};
use valex_protocol::{
    decode, encode, keys, Activation, Dense, Hello, Method, ObsNorm, PolicyParams, Rollout, RolloutPlan, Weights,
};

use crate::config::TransportConfig;
use crate::net::transport;

/// The echo key: only the probe uses it.
pub fn echo_key(run: &str) -> String {
    format!("valex/{run}/probe/echo")
}

/// Weights the probe derives from what it received, so the actor can check the learner read
/// every field: version = chunk_seq + 1, bounds from the Hello, normaliser = per-feature mean and
/// variance of the Rollout's observations, a linear πi with zero weights.
pub fn derived_weights(hello: &Hello, rollout: &Rollout) -> Weights {
    let d = rollout.obs_dim as usize;
    let rows = rollout.obs.len() / d;
    let mut mean = vec![0f64; d];
    let mut var = vec![0f64; d];
    for row in rollout.obs.chunks_exact(d) {
        for (m, x) in mean.iter_mut().zip(row) {
            *m += *x as f64 / rows as f64;
        }
    }
    for row in rollout.obs.chunks_exact(d) {
        for ((v, m), x) in var.iter_mut().zip(&mean).zip(row) {
            *v += (*x as f64 - m).powi(2) / rows as f64;
        }
    }
    Weights {
        version: rollout.chunk_seq + 1,
        method: Method::M1,
        lambda: 0.0,
        segment: 1,
        obs_dim: hello.obs_dim,
        act_dim: hello.act_dim,
        act_low: hello.act_low.clone(),
        act_high: hello.act_high.clone(),
        obs_norm: ObsNorm {
            mean: mean.iter().map(|&m| m as f32).collect(),
            var: var.iter().map(|&v| v as f32).collect(),
            eps: 1e-8,
            clip: 10.0,
        },
        plan: RolloutPlan { steps_per_chunk: rollout.t, sync: true },
        exploit: PolicyParams {
            layers: vec![Dense {
                in_dim: hello.obs_dim,
                out_dim: hello.act_dim,
                activation: Activation::Identity,
                weight: vec![0.0; (hello.obs_dim * hello.act_dim) as usize],
                bias: vec![0.0; hello.act_dim as usize],
            }],
            log_std: vec![0.0; hello.act_dim as usize],
        },
        explore: None,
    }
}

async fn next(inbox: &transport::Inbox, what: &str, timeout: Duration) -> Result<Vec<u8>> {
    let sample = tokio::time::timeout(timeout, inbox.recv_async())
        .await
        .with_context(|| {
            format!("no {what} within {timeout:?}: is an actor running `valex probe` against this endpoint?")
        })?
        .map_err(|e| anyhow::anyhow!("{e}"))?;
    Ok(transport::payload(&sample).into_owned())
}

pub async fn run(cfg: &TransportConfig, run: &str, timeout: Duration) -> Result<()> {
    keys::check_name("run", run)?;
    let session = transport::open(cfg).await?;
    println!("probe: listening on {:?} (mode {}), run {run:?}", cfg.listen, cfg.mode);
    let hellos = transport::subscribe(&session, keys::all(run, "hello")).await?;
    let rollouts = transport::subscribe(&session, keys::all(run, "rollout")).await?;
    let weights_pub = transport::reliable_publisher(&session, keys::weights(run)).await?;
    let echo_pub = transport::reliable_publisher(&session, echo_key(run)).await?;

    let hello: Hello = decode(&next(&hellos, "Hello", timeout).await?).context("decoding Hello")?;
    println!(
        "probe: Hello from {} on {} (pid {}): {} x {}, obs {}, act {}, {}",
        hello.actor_id,
        hello.host,
        hello.pid,
        hello.num_envs,
        hello.env_id,
        hello.obs_dim,
        hello.act_dim,
        hello.software
    );
    let bytes = next(&rollouts, "Rollout", timeout).await?;
    let rollout: Rollout = decode(&bytes).context("decoding Rollout")?;
    if rollout.obs_dim != hello.obs_dim || rollout.act_dim != hello.act_dim {
        bail!("Rollout spaces (obs {}, act {}) differ from the Hello's", rollout.obs_dim, rollout.act_dim);
    }
    println!(
        "probe: Rollout #{} from {}: T={} K={}, {} episode ends, {} bytes",
        rollout.chunk_seq,
        rollout.actor_id,
        rollout.t,
        rollout.k,
        rollout.num_done(),
        bytes.len()
    );
    let weights = encode(&derived_weights(&hello, &rollout));
    let queryable = session.declare_queryable(keys::weights(run)).await.map_err(|e| anyhow::anyhow!("{e}"))?;
    echo_pub.put(encode(&rollout)).await.map_err(|e| anyhow::anyhow!("{e}"))?;
    weights_pub.put(weights.clone()).await.map_err(|e| anyhow::anyhow!("{e}"))?;
    println!("probe: echoed the Rollout and published Weights ({} bytes); serving them to one query", weights.len());
    let query = tokio::time::timeout(timeout, queryable.recv_async())
        .await
        .context("no weights query arrived")?
        .map_err(|e| anyhow::anyhow!("{e}"))?;
    query.reply(keys::weights(run), weights).await.map_err(|e| anyhow::anyhow!("{e}"))?;
    // Let the reply leave before the session closes.
    tokio::time::sleep(Duration::from_millis(200)).await;
    println!("probe: ok");
    session.close().await.map_err(|e| anyhow::anyhow!("{e}"))?;
    Ok(())
}
