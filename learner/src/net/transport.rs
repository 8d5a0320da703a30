//! The zenoh session and the keys valex uses on it. Bytes in, bytes out: this module never looks
//! inside a message (the protocol crate decodes) and never touches numerics.

use anyhow::{Context, Result};
use zenoh::{
    handlers::FifoChannelHandler,
    pubsub::{Publisher, Subscriber},
    qos::CongestionControl,
    sample::Sample,
    Session,
};

pub use crate::config::TransportConfig;

/// Bounded depth of a [`subscribe`] queue (the probe's): when the reader falls behind, zenoh's
/// receive path waits instead of memory growing. The learner's ingest uses [`subscribe_with`]
/// and its own bounded queue, which never waits (`net::ingest`).
pub const QUEUE_DEPTH: usize = 256;

/// Largest zenoh message the session reassembles: the decoder's limit plus room for the key and
/// zenoh's own headers. zenoh's default (1 GiB) would let one bad sender make the learner
/// buffer a gigabyte per link before the decoder could refuse it.
pub const MAX_MESSAGE_SIZE: usize = valex_protocol::DEFAULT_MAX_PAYLOAD + (64 << 10);

/// Opens the session. Multicast scouting is off: explicit endpoints only, so concurrent runs and
/// tests on one host never find each other.
pub async fn open(cfg: &TransportConfig) -> Result<Session> {
    let mut config = match &cfg.zenoh_config {
        Some(path) => zenoh::Config::from_file(path)
            .map_err(|e| anyhow::anyhow!("{e}"))
            .with_context(|| format!("reading zenoh config {}", path.display()))?,
        None => zenoh::Config::default(),
    };
    let set = |config: &mut zenoh::Config, key: &str, value: String| {
        config.insert_json5(key, &value).map_err(|e| anyhow::anyhow!("zenoh config {key} = {value}: {e}"))
    };
    if !matches!(cfg.mode.as_str(), "router" | "peer" | "client") {
        anyhow::bail!("transport.mode must be router, peer or client, not {:?}", cfg.mode);
    }
    set(&mut config, "mode", format!("{:?}", cfg.mode))?;
    set(&mut config, "scouting/multicast/enabled", "false".into())?;
    set(&mut config, "transport/link/rx/max_message_size", MAX_MESSAGE_SIZE.to_string())?;
    if !cfg.listen.is_empty() && cfg.mode != "client" {
        set(&mut config, "listen/endpoints", serde_json::to_string(&cfg.listen)?)?;
    }
    if !cfg.connect.is_empty() {
        set(&mut config, "connect/endpoints", serde_json::to_string(&cfg.connect)?)?;
    }
    crate::net::tls_files::check(&config)?;
    zenoh::open(config)
        .await
        .map_err(|e| anyhow::anyhow!("{e}"))
        .with_context(|| format!("opening zenoh session ({} on {:?}, connect {:?})", cfg.mode, cfg.listen, cfg.connect))
}

pub type Inbox = Subscriber<FifoChannelHandler<Sample>>;

/// Subscribes to one stream of every actor: `valex/<run>/<stream>/*`.
pub async fn subscribe(session: &Session, key: String) -> Result<Inbox> {
    session
        .declare_subscriber(key.clone())
        .with(zenoh::handlers::FifoChannel::new(QUEUE_DEPTH))
        .await
        .map_err(|e| anyhow::anyhow!("{e}"))
        .with_context(|| format!("subscribing to {key}"))
}

/// Subscribes with a callback, run on zenoh's receive path for every sample: it must not wait.
pub async fn subscribe_with<F>(session: &Session, key: String, callback: F) -> Result<Subscriber<()>>
where
    F: Fn(Sample) + Send + Sync + 'static,
{
    session
        .declare_subscriber(key.clone())
        .callback(callback)
        .await
        .map_err(|e| anyhow::anyhow!("{e}"))
        .with_context(|| format!("subscribing to {key}"))
}

/// A publisher that blocks rather than drops under congestion (zenoh's default is Drop): weights
/// and control messages must arrive.
pub async fn reliable_publisher(session: &Session, key: String) -> Result<Publisher<'static>> {
    session
        .declare_publisher(key.clone())
        .congestion_control(CongestionControl::Block)
        .await
        .map_err(|e| anyhow::anyhow!("{e}"))
        .with_context(|| format!("declaring publisher {key}"))
}

/// The bytes of a sample, contiguous (zero-copy when zenoh received it in one slice).
pub fn payload(sample: &Sample) -> std::borrow::Cow<'_, [u8]> {
    sample.payload().to_bytes()
}
