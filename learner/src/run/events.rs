//! The learner's side of its actors during a run: what arrives (hellos, liveliness, episodes,
//! rollouts, drained from ingest's bounded per-actor queue), what goes out (weights, control),
//! who is registered and alive, which evaluations are pending. The loop of Algorithm 1
//! (`train.rs`) drives it.

use std::collections::{BTreeMap, VecDeque};
use std::path::PathBuf;
use std::sync::{Arc, RwLock};
use std::time::{Duration, Instant};

use anyhow::{bail, Result};
use indicatif::ProgressBar;
use tokio::signal::unix::Signal;
use valex_protocol::{encode, Command, Control, EpisodeStats, Hello, Rollout};

use crate::config::Config;
use crate::method::Spaces;
use crate::net::counters::Counters;
use crate::net::ingest::{Event, Ingest};
use crate::rl::episodes::EpisodeSummary;
use crate::run::checkpoint::TrainState;
use crate::run::guard::{Guard, Refusal};

#[derive(Debug, Clone, serde::Serialize)]
pub struct EvalResult {
    pub policy_version: u64,
    pub global_step: u64,
    #[serde(flatten)]
    pub summary: EpisodeSummary,
}

impl EvalResult {
    pub(super) fn from_episodes(version: u64, global_step: u64, eps: &[EpisodeStats]) -> EvalResult {
        let returns = eps.iter().map(|e| e.episode_return).collect();
        let lengths = eps.iter().map(|e| e.length).collect();
        let summary = EpisodeSummary::new(returns, lengths, eps.iter().map(|e| e.success));
        EvalResult { policy_version: version, global_step, summary }
    }
}

/// One registered actor.
#[derive(Debug, Clone)]
pub(super) struct ActorInfo {
    pub(super) alive: bool,
    /// When the learner last had a message or liveliness change from it.
    pub(super) last_seen: Instant,
    /// Its token flapped or it sent a stale chunk, so a chunk or a weights publication may have
    /// been lost on the way: it is sent [`Command::Resync`] until it delivers a chunk.
    pub(super) needs_resync: bool,
    pub(super) last_resync: Option<Instant>,
    /// K of its Hello: each of its chunks holds T·K steps, no more.
    pub(super) num_envs: u32,
}

impl ActorInfo {
    pub(super) fn new(num_envs: u32) -> ActorInfo {
        ActorInfo { alive: true, last_seen: Instant::now(), needs_resync: false, last_resync: None, num_envs }
    }
}

/// An evaluation asked of one actor, and its episodes as they arrive.
pub(super) struct PendingEval {
    pub(super) version: u64,
    pub(super) global_step: u64,
    pub(super) target: String,
    pub(super) episodes: Vec<EpisodeStats>,
}

/// Pause between two Resyncs to one actor: long enough for its chunk to arrive, so a repeat
/// rarely makes a duplicate (counted `ingest/stale` if it does); a repeat covers a Resync that
/// reached the router before the returning actor's control subscription did.
const RESYNC_EVERY: Duration = Duration::from_secs(2);

pub(super) struct Outbox {
    pub(super) weights: zenoh::pubsub::Publisher<'static>,
    pub(super) control: zenoh::pubsub::Publisher<'static>,
    /// What the weights queryable serves: always the latest publication.
    pub(super) current: Arc<RwLock<Arc<Vec<u8>>>>,
}

impl Outbox {
    pub(super) async fn publish_weights(&self, version: u64, bytes: Vec<u8>) -> Result<()> {
        let bytes = Arc::new(bytes);
        *self.current.write().expect("weights lock") = bytes.clone();
        // Off unless RUST_LOG enables this target: the wall-clock stamp bench/perf/scaling.py pairs with
        // each actor's receipt time (`--weights-log`) to measure broadcast latency.
        tracing::debug!(target: "valex_learner::broadcast", "weights v{version} published at unix {:.6}",
                        std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).unwrap_or_default().as_secs_f64());
        self.weights.put(bytes.as_ref().clone()).await.map_err(|e| anyhow::anyhow!("publishing weights: {e}"))
    }

    pub(super) async fn control(&self, target: Option<String>, command: Command) -> Result<()> {
        self.control
            .put(encode(&Control { target, command }))
            .await
            .map_err(|e| anyhow::anyhow!("publishing control: {e}"))
    }
}

/// Serves the current weights to late joiners.
pub(super) async fn serve_weights(
    session: zenoh::Session,
    key: String,
    current: Arc<RwLock<Arc<Vec<u8>>>>,
) -> Result<()> {
    let queryable = session.declare_queryable(key.clone()).await.map_err(|e| anyhow::anyhow!("{e}"))?;
    while let Ok(query) = queryable.recv_async().await {
        let bytes = current.read().expect("weights lock").clone();
        if bytes.is_empty() {
            continue; // nothing published yet: the actor retries
        }
        if let Err(e) = query.reply(key.clone(), bytes.as_ref().clone()).await {
            tracing::debug!("weights reply failed: {e}");
        }
    }
    Ok(())
}

/// Checks an actor's Hello against the run; the error text is what the actor is told.
pub(super) fn check_hello(cfg: &Config, spaces: Option<&Spaces>, h: &Hello) -> std::result::Result<(), String> {
    if h.env_id != cfg.env.id {
        return Err(format!("env {} differs from the run's {}", h.env_id, cfg.env.id));
    }
    // Decoding already checked that the layout parses and fills obs_dim; here it must be the run's.
    let want = spaces.map(|s| &s.obs_layout).or(cfg.env.obs_layout.as_ref());
    if let Some(want) = want.filter(|w| **w != h.obs_layout) {
        return Err(format!(
            "observation layout {:?} differs from the run's {want:?} (env.obs_layout; \"\" is a Box)",
            h.obs_layout
        ));
    }
    if let Some(s) = spaces {
        if h.obs_dim as usize != s.obs_dim || h.act_dim as usize != s.act_dim {
            return Err(format!(
                "spaces obs {} / act {} differ from the run's obs {} / act {}",
                h.obs_dim, h.act_dim, s.obs_dim, s.act_dim
            ));
        }
        if h.act_low != s.act_low || h.act_high != s.act_high {
            return Err("action bounds differ from the run's".into());
        }
    }
    Ok(())
}

/// Where an arriving episode goes.
#[derive(Debug, PartialEq, Eq)]
pub(super) enum EpisodeFate {
    /// Joins evaluation `id`.
    Eval(u64),
    /// Counted with the training episodes of its version.
    Training,
    /// From an actor the evaluation was not asked of, of a version other than the asked one or
    /// newer, of a version never published (it would wait for ever to be counted), or for an
    /// evaluation that is not pending: counted in `ingest/refused_episodes`, never stored.
    Refused,
}

/// The fate of `ep`, given the pending evaluations and the newest version published.
pub(super) fn episode_fate(ep: &EpisodeStats, evals: &BTreeMap<u64, PendingEval>, published: u64) -> EpisodeFate {
    if ep.policy_version > published {
        return EpisodeFate::Refused;
    }
    match ep.eval_request {
        None => EpisodeFate::Training,
        Some(id) => match evals.get(&id) {
            Some(e) if e.target == ep.actor_id && ep.policy_version >= e.version => EpisodeFate::Eval(id),
            _ => EpisodeFate::Refused,
        },
    }
}

/// Training episodes by the version that played them, then actor: (return, length, success).
pub(super) type PendingEpisodes = BTreeMap<u64, BTreeMap<String, Vec<(f64, u32, Option<bool>)>>>;

pub(super) struct Loop {
    pub(super) cfg: Config,
    pub(super) session: zenoh::Session,
    pub(super) run_dir: PathBuf,
    pub(super) ingest: Ingest,
    pub(super) out: Outbox,
    pub(super) counters: Arc<Counters>,
    pub(super) actors: BTreeMap<String, ActorInfo>,
    /// Training episodes not yet counted, by the version that played them, then actor, in
    /// arrival order: counted in that order once the version's batch is in, so a sync run's
    /// metrics do not depend on message timing.
    pub(super) pending_episodes: PendingEpisodes,
    pub(super) recent_returns: VecDeque<f64>,
    /// `is_success` of the recent episodes whose env reports it.
    pub(super) recent_successes: VecDeque<bool>,
    pub(super) recent_lengths: VecDeque<u32>,
    pub(super) episodes_total: u64,
    pub(super) evals: BTreeMap<u64, PendingEval>,
    /// Async: chunks beyond their actor's share of the last batch, offered to the next one first.
    pub(super) deferred: Vec<Rollout>,
    /// The newest policy version published: no actor can have played a later one.
    pub(super) published: u64,
    /// Evaluations whose episodes are all in, oldest first, not yet in `metrics.jsonl`: one goes
    /// into each iteration's row, so two finishing together both reach it.
    pub(super) evaluated: VecDeque<EvalResult>,
    pub(super) next_eval_id: u64,
    pub(super) last_event: Instant,
    pub(super) progress: ProgressBar,
    /// M2: share of the last batch's steps on which the selector chose πi, and its mean D.
    pub(super) selector: Option<(f64, f64)>,
    /// SIGINT / SIGTERM listeners, installed once at start: a signal that arrives during an
    /// update is kept until the loop next waits.
    pub(super) interrupt: Signal,
    pub(super) terminate: Signal,
    /// Chunks refused for bad numbers, per actor.
    pub(super) guard: Guard,
}

const RECENT: usize = 100;

impl Loop {
    /// Waits for the next event, failing after the stall timeout (actors gone or never came).
    pub(super) async fn next_event(&mut self, tick: Duration) -> Result<Option<Event>> {
        tokio::select! {
            e = self.ingest.queue.pop() => {
                self.last_event = Instant::now();
                Ok(Some(e))
            }
            _ = tokio::time::sleep(tick) => {
                let stall = Duration::from_secs(self.cfg.actors.stall_timeout_s);
                if self.last_event.elapsed() > stall {
                    let links = self.links().await;
                    bail!("no message from any actor for {} s (actors.stall_timeout_s): are actors running with --run {}? \
                           The learner's zenoh links: {links}. Actors last seen: {}",
                        stall.as_secs(), self.cfg.run.name, self.last_seen());
                }
                Ok(None)
            }
            _ = self.interrupt.recv() => bail!(Interrupted),
            _ = self.terminate.recv() => bail!(Interrupted),
        }
    }

    /// The links the zenoh session has open right now (to the router, or from each client when
    /// the learner routes): what it is actually connected to, whatever the config asked for.
    pub(super) async fn links(&self) -> String {
        let links: Vec<String> =
            self.session.info().links().await.map(|l| format!("{} → {} ({})", l.src(), l.dst(), l.zid())).collect();
        if links.is_empty() {
            let t = &self.cfg.transport;
            format!("none open (mode {}, listen {:?}, connect {:?})", t.mode, t.listen, t.connect)
        } else {
            links.join(", ")
        }
    }

    pub(super) fn last_seen(&self) -> String {
        if self.actors.is_empty() {
            return "none ever joined".into();
        }
        let seen: Vec<String> = self
            .actors
            .iter()
            .map(|(id, a)| {
                format!(
                    "{id} {:.0} s ago ({})",
                    a.last_seen.elapsed().as_secs_f64(),
                    if a.alive { "live" } else { "left" }
                )
            })
            .collect();
        seen.join(", ")
    }

    /// Sends [`Command::Resync`] for `version` to each live actor that needs one and has not
    /// delivered a chunk of this collection, at most once per [`RESYNC_EVERY`].
    pub(super) async fn send_resyncs(
        &mut self,
        version: u64,
        delivered: &BTreeMap<String, Vec<Rollout>>,
    ) -> Result<()> {
        let due: Vec<String> = self
            .actors
            .iter()
            .filter(|(id, a)| a.alive && a.needs_resync && !delivered.contains_key(*id))
            .filter(|(_, a)| a.last_resync.is_none_or(|t| t.elapsed() >= RESYNC_EVERY))
            .map(|(id, _)| id.clone())
            .collect();
        for id in due {
            self.progress.suspend(|| {
                tracing::info!("actor {id}: resync to v{version} (its chunk or our weights may have been lost)")
            });
            self.out.control(Some(id.clone()), Command::Resync { policy_version: version }).await?;
            if let Some(a) = self.actors.get_mut(&id) {
                a.last_resync = Some(Instant::now());
            }
        }
        Ok(())
    }

    /// An actor's chunk joined the batch, or was refused: what that says about its sync state.
    pub(super) fn chunk_outcome(&mut self, actor: &str, admitted: bool, stale: bool) {
        if let Some(a) = self.actors.get_mut(actor) {
            if admitted {
                a.needs_resync = false;
                a.last_resync = None;
            } else if stale && !a.needs_resync {
                a.needs_resync = true; // it is behind: it may have missed a publication
            }
        }
    }

    /// A chunk of `actor` refused for `refusal`: counted, asked for again at once, and the run's
    /// end once too many of its chunks in a row were.
    pub(super) fn refuse_chunk(&mut self, actor: &str, refusal: &Refusal) -> Result<()> {
        let Some(a) = self.actors.get_mut(actor) else { return Ok(()) };
        a.needs_resync = true;
        a.last_resync = None;
        self.progress.suspend(|| tracing::warn!("actor {actor}: chunk refused, {}", refusal.what));
        self.guard.refuse(actor, refusal, self.cfg.guard.max_refused_chunks)
    }

    /// Handles what is not a rollout; returns the rollout, if it was one.
    pub(super) async fn handle(&mut self, e: Event, spaces: Option<&Spaces>) -> Result<Option<Rollout>> {
        let sender = match &e {
            Event::Hello(h) => &h.actor_id,
            Event::Rollout(r) => &r.actor_id,
            Event::Episode(ep) => &ep.actor_id,
            Event::Alive { actor, .. } => actor,
            Event::Refused { actor, .. } => actor,
        };
        if let Some(a) = self.actors.get_mut(sender) {
            a.last_seen = Instant::now();
        }
        match e {
            Event::Hello(h) => {
                match check_hello(&self.cfg, spaces, &h) {
                    Ok(()) => {
                        if !self.actors.contains_key(&h.actor_id) {
                            self.progress.suspend(|| {
                                tracing::info!(
                                    "actor {} joined from {} ({} × {})",
                                    h.actor_id,
                                    h.host,
                                    h.num_envs,
                                    h.env_id
                                )
                            });
                        }
                        let a = self.actors.entry(h.actor_id.clone()).or_insert_with(|| ActorInfo::new(h.num_envs));
                        a.alive = true;
                        a.num_envs = h.num_envs;
                    }
                    Err(reason) => {
                        Counters::bump(&self.counters.refused, 1);
                        self.progress.suspend(|| tracing::warn!("refused actor {}: {reason}", h.actor_id));
                        self.out.control(Some(h.actor_id.clone()), Command::Reject { reason }).await?;
                    }
                }
                Ok(None)
            }
            Event::Alive { actor, alive } => {
                if let Some(a) = self.actors.get_mut(&actor) {
                    let flapped = a.alive != alive;
                    if a.alive && !alive {
                        self.progress.suspend(|| tracing::warn!("actor {actor} left"));
                    } else if !a.alive && alive {
                        self.progress.suspend(|| tracing::info!("actor {actor} is back"));
                        // Its session was dropped: what it sent or was sent meanwhile may be lost.
                        a.needs_resync = true;
                        a.last_resync = None;
                    }
                    a.alive = alive;
                    if flapped {
                        self.reassign_evals(&actor).await?;
                    }
                }
                Ok(None)
            }
            Event::Episode(ep) => {
                match episode_fate(&ep, &self.evals, self.published) {
                    EpisodeFate::Eval(id) => {
                        if let Some(e) = self.evals.get_mut(&id) {
                            e.episodes.push(ep);
                        }
                    }
                    EpisodeFate::Refused => Counters::bump(&self.counters.refused_episodes, 1),
                    EpisodeFate::Training => self
                        .pending_episodes
                        .entry(ep.policy_version)
                        .or_default()
                        .entry(ep.actor_id)
                        .or_default()
                        .push((ep.episode_return, ep.length, ep.success)),
                }
                Ok(None)
            }
            Event::Rollout(r) => Ok(Some(r)),
            Event::Refused { actor, field, what } => {
                self.refuse_chunk(&actor, &Refusal { field, what })?;
                Ok(None)
            }
        }
    }

    /// Counts the episodes played by versions up to `version`.
    pub(super) fn count_episodes(&mut self, version: u64) {
        let later = self.pending_episodes.split_off(&(version + 1));
        for (_, by_actor) in std::mem::replace(&mut self.pending_episodes, later) {
            for (ret, len, success) in by_actor.into_values().flatten() {
                self.episodes_total += 1;
                if let Some(s) = success {
                    self.recent_successes.push_back(s);
                    if self.recent_successes.len() > RECENT {
                        self.recent_successes.pop_front();
                    }
                }
                self.recent_returns.push_back(ret);
                self.recent_lengths.push_back(len);
                if self.recent_returns.len() > RECENT {
                    self.recent_returns.pop_front();
                    self.recent_lengths.pop_front();
                }
            }
        }
    }

    pub(super) fn recent_return(&self) -> Option<f64> {
        (!self.recent_returns.is_empty())
            .then(|| self.recent_returns.iter().sum::<f64>() / self.recent_returns.len() as f64)
    }

    /// Asks one live actor to evaluate πi of `version`; results arrive as events.
    pub(super) async fn request_eval(&mut self, version: u64, global_step: u64) -> Result<Option<u64>> {
        let Some(target) = self.actors.iter().find(|(_, a)| a.alive).map(|(id, _)| id.clone()) else {
            return Ok(None);
        };
        let id = self.next_eval_id;
        self.next_eval_id += 1;
        self.evals.insert(id, PendingEval { version, global_step, target: target.clone(), episodes: Vec::new() });
        let episodes = self.cfg.eval.episodes;
        self.out.control(Some(target), Command::Evaluate { request_id: id, episodes, policy_version: version }).await?;
        Ok(Some(id))
    }

    /// The evaluations asked of `actor`, asked again under new ids of a live actor (itself if it
    /// is back): an actor whose session dropped cannot tell that from a new learner, and drops the
    /// requests it held, and some of its episodes may have been lost. Late episodes of the old
    /// ids are ignored, so no evaluation mixes two attempts.
    pub(super) async fn reassign_evals(&mut self, actor: &str) -> Result<()> {
        let ids: Vec<u64> = self.evals.iter().filter(|(_, e)| e.target == actor).map(|(id, _)| *id).collect();
        for id in ids {
            if let Some(e) = self.evals.remove(&id) {
                if let Some(new) = self.request_eval(e.version, e.global_step).await? {
                    self.progress.suspend(|| {
                        tracing::info!("evaluation {id} of v{} asked again as {new} (actor {actor} flapped)", e.version)
                    });
                }
            }
        }
        Ok(())
    }

    /// Moves the evaluations whose episodes are all in to `evaluated`.
    pub(super) fn collect_finished_evals(&mut self) {
        let need = self.cfg.eval.episodes as usize;
        let done: Vec<u64> = self.evals.iter().filter(|(_, e)| e.episodes.len() >= need).map(|(id, _)| *id).collect();
        for id in done {
            if let Some(mut e) = self.evals.remove(&id) {
                e.episodes.truncate(need);
                self.evaluated.push_back(EvalResult::from_episodes(e.version, e.global_step, &e.episodes));
            }
        }
    }
}

/// Marker error for Ctrl-C, so the CLI can exit 130 after a clean shutdown.
#[derive(Debug, thiserror::Error)]
#[error("interrupted")]
pub struct Interrupted;

/// Asks for the final evaluation of πi and waits for it; writes `eval.json`.
pub(super) async fn final_eval(lp: &mut Loop, state: &TrainState) -> Result<Option<EvalResult>> {
    if lp.request_eval(state.version, state.global_step).await?.is_none() {
        tracing::warn!("no live actor for the final evaluation");
        return Ok(None);
    }
    lp.progress.set_message(format!("evaluating πi v{} ({} episodes)", state.version, lp.cfg.eval.episodes));
    let deadline = Instant::now() + Duration::from_secs(lp.cfg.eval.timeout_s);
    loop {
        lp.collect_finished_evals();
        // The others stay in `evaluated` for the caller to report.
        if let Some(i) = lp.evaluated.iter().position(|e| e.policy_version == state.version) {
            let ev = lp.evaluated.remove(i).expect("position is in range");
            std::fs::write(lp.run_dir.join("eval.json"), serde_json::to_vec_pretty(&ev)?)?;
            return Ok(Some(ev));
        }
        if Instant::now() > deadline {
            bail!("the final evaluation did not finish within {} s (eval.timeout_s)", lp.cfg.eval.timeout_s);
        }
        if !lp.evals.values().any(|e| e.version == state.version) {
            // Its actor left with no other live one to take it over: ask whoever comes back.
            lp.request_eval(state.version, state.global_step).await?;
        }
        if let Some(e) = lp.next_event(Duration::from_millis(200)).await? {
            lp.handle(e, None).await?;
        }
    }
}

#[cfg(test)]
mod tests;
