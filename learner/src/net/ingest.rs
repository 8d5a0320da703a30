//! Ingest: every actor message takes one path. A zenoh callback hands the sample to `accept`
//! (count the bytes, decode, validate, check the sender's key), and what passes goes into one
//! bounded [`FairQueue`] lane per actor, which the run loop drains. Refused input never takes queue
//! space; accepted input beyond the budget evicts the heaviest sender's oldest message, counted.
//! The callback never waits, so a flood neither blocks zenoh's receive path (weights queries,
//! other actors) nor grows memory.

use std::collections::BTreeMap;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use anyhow::Result;
use serde_json::{json, Map, Value};
use valex_protocol::{decode, keys, EpisodeStats, Hello, ProtocolError, Rollout, DEFAULT_MAX_PAYLOAD};
use zenoh::{pubsub::Subscriber, sample::Sample, sample::SampleKind, Session};

use crate::net::counters::Counters;
use crate::net::queue::FairQueue;
use crate::net::transport;

/// Decoded, validated input, in arrival order per actor.
pub enum Event {
    Hello(Hello),
    Rollout(Rollout),
    Episode(EpisodeStats),
    Alive {
        actor: String,
        alive: bool,
    },
    /// A chunk published on `actor`'s key that the decoder refused: `field` at fault (or the
    /// refusal's reason when no field is) and the error, for the run's per-actor count of refused
    /// chunks (docs/design.md §2 "Bad numbers").
    Refused {
        actor: String,
        field: &'static str,
        what: String,
    },
}

/// Budget of the ingest queue, in bytes of accepted payload plus [`ENTRY_COST`] per message.
///
/// Four maximum-size messages (`DEFAULT_MAX_PAYLOAD`, 64 MiB): a sync batch arrives while the
/// runner is collecting, i.e. draining the queue, so the queue only holds what arrives between
/// two pops plus what arrives during an update (async chunks, episodes); a sync actor sends
/// nothing while it waits for weights. Per-sender eviction keeps a flood from displacing another
/// actor's chunk unless the honest backlog alone exceeds 256 MiB (e.g. > 5 in-flight 50 MB
/// Humanoid-size chunks during one update, in async mode, where the oldest are the stalest
/// anyway). The learner's RSS under a flood is this plus zenoh's buffers: bench/results/ingest.json.
pub const QUEUE_BUDGET: u64 = 256 << 20;

/// Queue cost of one message on top of its payload bytes: the decoded struct, its strings and
/// the queue's own entries, rounded up. Makes the byte budget bound the count of tiny messages.
pub const ENTRY_COST: u64 = 256;

/// The running ingest: its subscribers (undeclared when dropped) and the queue they fill.
pub struct Ingest {
    pub queue: Arc<FairQueue<Event>>,
    _subscribers: Vec<Subscriber<()>>,
}

struct Shared {
    counters: Arc<Counters>,
    refusals: Mutex<RefusalLog>,
    queue: Arc<FairQueue<Event>>,
}

/// Subscribes to every actor stream of `run` (Hello, Episode, Rollout, liveliness), queueing
/// into a queue of `budget` bytes ([`QUEUE_BUDGET`] in a run).
pub async fn start(session: &Session, run: &str, counters: Arc<Counters>, budget: u64) -> Result<Ingest> {
    let queue = Arc::new(FairQueue::new(budget));
    let shared = Arc::new(Shared { counters, refusals: Mutex::new(RefusalLog::default()), queue: queue.clone() });
    let alive = {
        let shared = shared.clone();
        session
            .liveliness()
            .declare_subscriber(keys::all(run, "alive"))
            .history(true)
            .callback(move |s: Sample| {
                if let Some(actor) = keys::actor_of(s.key_expr().as_str()) {
                    let alive = s.kind() == SampleKind::Put;
                    shared.queue.push(actor, ENTRY_COST, Event::Alive { actor: actor.to_string(), alive });
                }
            })
            .await
            .map_err(|e| anyhow::anyhow!("{e}"))?
    };
    let subscribers = vec![
        alive,
        stream(session, keys::all(run, "hello"), &shared, |m: &Hello| &m.actor_id, Event::Hello, false).await?,
        stream(session, keys::all(run, "episode"), &shared, |m: &EpisodeStats| &m.actor_id, Event::Episode, false)
            .await?,
        stream(session, keys::all(run, "rollout"), &shared, |m: &Rollout| &m.actor_id, Event::Rollout, true).await?,
    ];
    Ok(Ingest { queue, _subscribers: subscribers })
}

/// One actor stream: every sample through [`accept`]; what passes goes into its actor's lane,
/// costing its payload bytes. With `report_refused` (rollouts), a refusal goes into the lane too,
/// as an [`Event::Refused`] costing [`ENTRY_COST`]: a flood of them evicts only its sender's.
async fn stream<M: valex_protocol::Message + 'static>(
    session: &Session,
    key: String,
    shared: &Arc<Shared>,
    actor: fn(&M) -> &String,
    event: fn(M) -> Event,
    report_refused: bool,
) -> Result<Subscriber<()>> {
    let shared = shared.clone();
    transport::subscribe_with(session, key, move |s: Sample| {
        let size = s.payload().len() as u64;
        let lane = keys::actor_of(s.key_expr().as_str()).unwrap_or_default();
        match accept(&s, &shared.counters, &shared.refusals, actor, event) {
            Ok(e) => shared.queue.push(lane, size + ENTRY_COST, e),
            Err(e) if report_refused && !lane.is_empty() => {
                let field = match &e {
                    ProtocolError::NonFinite { field, .. }
                    | ProtocolError::Shape { field, .. }
                    | ProtocolError::Invalid { field, .. } => field,
                    e => e.reason(),
                };
                let what = format!("{e} (refused by the decoder)");
                shared.queue.push(lane, ENTRY_COST, Event::Refused { actor: lane.to_string(), field, what });
            }
            Err(_) => {}
        }
    })
    .await
}

/// The one path every actor message takes: its bytes counted (`ingest/mb`), decoded and
/// validated, and checked to come from the actor whose key it was published on. A refusal is
/// counted by reason and logged once per sender per minute (docs/design.md §4 "Limits").
fn accept<M: valex_protocol::Message>(
    s: &Sample,
    counters: &Counters,
    refusals: &Mutex<RefusalLog>,
    actor: fn(&M) -> &String,
    event: fn(M) -> Event,
) -> std::result::Result<Event, ProtocolError> {
    let key = s.key_expr().as_str();
    let size = s.payload().len();
    Counters::bump(&counters.bytes_in, size as u64);
    if size > DEFAULT_MAX_PAYLOAD {
        // Refused before `payload` would copy a fragmented oversized sample into one buffer.
        let e = ProtocolError::TooLarge { size, limit: DEFAULT_MAX_PAYLOAD };
        refusals.lock().expect("refusal log lock").note(counters, key, &e);
        return Err(e);
    }
    let bytes = transport::payload(s);
    decode::<M>(&bytes).and_then(|m| same_actor(key, actor(&m)).map(|_| event(m))).inspect_err(|e| {
        refusals.lock().expect("refusal log lock").note(counters, key, e);
    })
}

/// Logs a refused message at most once per sender per minute; counts all of them.
#[derive(Default)]
struct RefusalLog {
    last: BTreeMap<String, Instant>,
}

/// Senders remembered by the refusal log: a flood of sender names cannot grow it (or the log)
/// without bound; beyond this many senders in a minute, refusals are counted but not logged.
const LOGGED_SENDERS: usize = 1024;

impl RefusalLog {
    fn note(&mut self, counters: &Counters, key: &str, err: &ProtocolError) {
        counters.bump_invalid(err.reason());
        let sender = keys::actor_of(key).unwrap_or(key);
        let now = Instant::now();
        let minute = Duration::from_secs(60);
        if self.last.get(sender).is_some_and(|t| now.duration_since(*t) <= minute) {
            return;
        }
        if self.last.len() >= LOGGED_SENDERS && !self.last.contains_key(sender) {
            self.last.retain(|_, t| now.duration_since(*t) <= minute);
            if self.last.len() >= LOGGED_SENDERS {
                return;
            }
        }
        tracing::warn!(
            "dropped a message on {key}: {err} (further ones from {sender} are counted, logged once a minute)"
        );
        self.last.insert(sender.to_string(), now);
    }
}

/// A message must name the actor whose key it was published on: one actor cannot fill
/// another's share of a sync batch.
fn same_actor(key: &str, actor_id: &str) -> std::result::Result<(), ProtocolError> {
    match keys::actor_of(key) {
        Some(k) if k == actor_id => Ok(()),
        k => Err(ProtocolError::Invalid {
            field: "actor_id",
            reason: format!("{actor_id:?} published on the key of {:?}", k.unwrap_or("")),
        }),
    }
}

/// The `ingest/*` metrics: bytes in, refusals (total and by reason), the runner's stale and
/// refused chunks, and what the queue dropped and held at most.
pub fn metrics(counters: &Counters, queue: &FairQueue<Event>, row: &mut Map<String, Value>) {
    row.insert("ingest/invalid".into(), json!(Counters::get(&counters.invalid)));
    for (reason, n) in counters.invalid_by_reason.lock().expect("counters lock").iter() {
        row.insert(format!("ingest/invalid_{reason}"), json!(n));
    }
    row.insert("ingest/stale".into(), json!(Counters::get(&counters.stale)));
    row.insert("ingest/refused".into(), json!(Counters::get(&counters.refused)));
    row.insert("ingest/refused_episodes".into(), json!(Counters::get(&counters.refused_episodes)));
    row.insert("ingest/mb".into(), json!(Counters::get(&counters.bytes_in) as f64 / 1e6));
    let q = queue.stats();
    row.insert("ingest/dropped_overflow".into(), json!(q.evicted));
    row.insert("ingest/dropped_overflow_mb".into(), json!(q.evicted_cost as f64 / 1e6));
    row.insert("ingest/queue_peak_mb".into(), json!(q.peak_cost as f64 / 1e6));
}
