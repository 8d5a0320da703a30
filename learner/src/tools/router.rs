//! `valex-learner router`: a plain zenoh router, for deployments (and the multi-host tests) that
//! separate routing from learning without installing zenohd. It takes the same JSON5 config as
//! `zenohd -c` (deploy/zenoh/make-config.py router), so TLS and access control are zenoh's own.

use anyhow::{Context, Result};
use tokio::signal::unix::{signal, SignalKind};

use crate::config::TransportConfig;
use crate::net::transport;

/// Routes until SIGINT or SIGTERM, then closes the session.
pub async fn run(cfg: &TransportConfig) -> Result<()> {
    let mut interrupt = signal(SignalKind::interrupt()).context("installing the SIGINT handler")?;
    let mut terminate = signal(SignalKind::terminate()).context("installing the SIGTERM handler")?;
    let session = transport::open(cfg).await?;
    tracing::info!("zenoh router {} listening on {:?}, connected to {:?}", session.zid(), cfg.listen, cfg.connect);
    tokio::select! {
        _ = interrupt.recv() => {}
        _ = terminate.recv() => {}
    }
    session.close().await.map_err(|e| anyhow::anyhow!("closing the router session: {e}"))
}
