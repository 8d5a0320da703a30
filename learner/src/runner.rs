//! The training loop: joins the transport (events in, weights and control out) with the
//! numerics (`Algo`). Ingest (`ingest.rs`) decodes and validates on zenoh's receive path into a
//! bounded per-actor queue that this loop drains; the update runs on a blocking thread, so serving
//! weights and receiving never stall behind it and a flood cannot grow memory without bound.

use std::collections::{BTreeMap, VecDeque};
use std::path::PathBuf;
use std::sync::{Arc, RwLock};
use std::time::{Duration, Instant};

use anyhow::{bail, Context, Result};
use indicatif::{ProgressBar, ProgressStyle};
use serde_json::{json, Map, Value};
use tokio::signal::unix::{signal, Signal, SignalKind};
use valex_protocol::{encode, keys, Command, Control, EpisodeStats, Hello, Method, Rollout, RolloutPlan};

use crate::algo::{Algo, Spaces};
use crate::buffer::{admit_chunk, Batch};
use crate::checkpoint::{self, TrainState};
use crate::config::{Config, Mode};
use crate::evaluate::EpisodeSummary;
use crate::ingest::{self, Event, Ingest};
use crate::metrics::{trained_chunks, Counters, MetricsWriter};
use crate::supervisor::{self, LocalActors};
use crate::transport;

/// Result of a finished run, printed by the CLI.
#[derive(Debug)]
pub struct Summary {
    pub run_dir: PathBuf,
    pub iterations: u64,
    pub global_step: u64,
    pub wall_s: f64,
    pub eval: Option<EvalResult>,
}

#[derive(Debug, Clone, serde::Serialize)]
pub struct EvalResult {
    pub policy_version: u64,
    pub global_step: u64,
    #[serde(flatten)]
    pub summary: EpisodeSummary,
}

impl EvalResult {
    fn from_episodes(version: u64, global_step: u64, eps: &[EpisodeStats]) -> EvalResult {
        let returns = eps.iter().map(|e| e.episode_return).collect();
        let lengths = eps.iter().map(|e| e.length).collect();
        let summary = EpisodeSummary::new(returns, lengths, eps.iter().map(|e| e.success));
        EvalResult { policy_version: version, global_step, summary }
    }
}

/// One registered actor.
#[derive(Debug, Clone)]
struct ActorInfo {
    alive: bool,
    /// When the learner last had a message or liveliness change from it.
    last_seen: Instant,
    /// Its token flapped or it sent a stale chunk, so a chunk or a weights publication may have
    /// been lost on the way: it is sent [`Command::Resync`] until it delivers a chunk.
    needs_resync: bool,
    last_resync: Option<Instant>,
}

impl ActorInfo {
    fn new() -> ActorInfo {
        ActorInfo { alive: true, last_seen: Instant::now(), needs_resync: false, last_resync: None }
    }
}

/// An evaluation asked of one actor, and its episodes as they arrive.
struct PendingEval {
    version: u64,
    global_step: u64,
    target: String,
    episodes: Vec<EpisodeStats>,
}

/// Pause between two Resyncs to one actor: long enough for its chunk to arrive, so a repeat
/// rarely makes a duplicate (counted `ingest/stale` if it does); a repeat covers a Resync that
/// reached the router before the returning actor's control subscription did.
const RESYNC_EVERY: Duration = Duration::from_secs(2);

struct Outbox {
    weights: zenoh::pubsub::Publisher<'static>,
    control: zenoh::pubsub::Publisher<'static>,
    /// What the weights queryable serves: always the latest publication.
    current: Arc<RwLock<Arc<Vec<u8>>>>,
}

impl Outbox {
    async fn publish_weights(&self, version: u64, bytes: Vec<u8>) -> Result<()> {
        let bytes = Arc::new(bytes);
        *self.current.write().expect("weights lock") = bytes.clone();
        // Off unless RUST_LOG enables this target: the wall-clock stamp bench/scaling.py pairs with
        // each actor's receipt time (`--weights-log`) to measure broadcast latency.
        tracing::debug!(target: "valex_learner::broadcast", "weights v{version} published at unix {:.6}",
                        std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).unwrap_or_default().as_secs_f64());
        self.weights.put(bytes.as_ref().clone()).await.map_err(|e| anyhow::anyhow!("publishing weights: {e}"))
    }

    async fn control(&self, target: Option<String>, command: Command) -> Result<()> {
        self.control
            .put(encode(&Control { target, command }))
            .await
            .map_err(|e| anyhow::anyhow!("publishing control: {e}"))
    }
}

/// Serves the current weights to late joiners.
async fn serve_weights(session: zenoh::Session, key: String, current: Arc<RwLock<Arc<Vec<u8>>>>) -> Result<()> {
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
fn check_hello(cfg: &Config, spaces: Option<&Spaces>, h: &Hello) -> std::result::Result<(), String> {
    if h.env_id != cfg.env.id {
        return Err(format!("env {} differs from the run's {}", h.env_id, cfg.env.id));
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

struct Loop {
    cfg: Config,
    session: zenoh::Session,
    run_dir: PathBuf,
    ingest: Ingest,
    out: Outbox,
    counters: Arc<Counters>,
    actors: BTreeMap<String, ActorInfo>,
    /// Training episodes not yet counted, by the version that played them, then actor, in
    /// arrival order: counted in that order once the version's batch is in, so a sync run's
    /// metrics do not depend on message timing.
    pending_episodes: BTreeMap<u64, BTreeMap<String, Vec<(f64, u32, Option<bool>)>>>,
    recent_returns: VecDeque<f64>,
    /// `is_success` of the recent episodes whose env reports it.
    recent_successes: VecDeque<bool>,
    recent_lengths: VecDeque<u32>,
    episodes_total: u64,
    evals: BTreeMap<u64, PendingEval>,
    next_eval_id: u64,
    last_event: Instant,
    progress: ProgressBar,
    /// M2: share of the last batch's steps on which the selector chose πi, and its mean D.
    selector: Option<(f64, f64)>,
    /// SIGINT / SIGTERM listeners, installed once at start: a signal that arrives during an
    /// update is kept until the loop next waits.
    interrupt: Signal,
    terminate: Signal,
}

const RECENT: usize = 100;

impl Loop {
    /// Waits for the next event, failing after the stall timeout (actors gone or never came).
    async fn next_event(&mut self, tick: Duration) -> Result<Option<Event>> {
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
    async fn links(&self) -> String {
        let links: Vec<String> = self.session.info().links().await.map(|l| format!("{} → {} ({})", l.src(), l.dst(), l.zid())).collect();
        if links.is_empty() {
            let t = &self.cfg.transport;
            format!("none open (mode {}, listen {:?}, connect {:?})", t.mode, t.listen, t.connect)
        } else {
            links.join(", ")
        }
    }

    fn last_seen(&self) -> String {
        if self.actors.is_empty() {
            return "none ever joined".into();
        }
        let seen: Vec<String> = self
            .actors
            .iter()
            .map(|(id, a)| format!("{id} {:.0} s ago ({})", a.last_seen.elapsed().as_secs_f64(), if a.alive { "live" } else { "left" }))
            .collect();
        seen.join(", ")
    }

    /// Sends [`Command::Resync`] for `version` to each live actor that needs one and has not
    /// delivered a chunk of this collection, at most once per [`RESYNC_EVERY`].
    async fn send_resyncs(&mut self, version: u64, delivered: &BTreeMap<String, Vec<Rollout>>) -> Result<()> {
        let due: Vec<String> = self
            .actors
            .iter()
            .filter(|(id, a)| a.alive && a.needs_resync && !delivered.contains_key(*id))
            .filter(|(_, a)| a.last_resync.is_none_or(|t| t.elapsed() >= RESYNC_EVERY))
            .map(|(id, _)| id.clone())
            .collect();
        for id in due {
            self.progress.suspend(|| tracing::info!("actor {id}: resync to v{version} (its chunk or our weights may have been lost)"));
            self.out.control(Some(id.clone()), Command::Resync { policy_version: version }).await?;
            if let Some(a) = self.actors.get_mut(&id) {
                a.last_resync = Some(Instant::now());
            }
        }
        Ok(())
    }

    /// An actor's chunk joined the batch, or was refused: what that says about its sync state.
    fn chunk_outcome(&mut self, actor: &str, admitted: bool, stale: bool) {
        if let Some(a) = self.actors.get_mut(actor) {
            if admitted {
                a.needs_resync = false;
                a.last_resync = None;
            } else if stale && !a.needs_resync {
                a.needs_resync = true; // it is behind: it may have missed a publication
            }
        }
    }

    /// Handles what is not a rollout; returns the rollout, if it was one.
    async fn handle(&mut self, e: Event, spaces: Option<&Spaces>) -> Result<Option<Rollout>> {
        let sender = match &e {
            Event::Hello(h) => &h.actor_id,
            Event::Rollout(r) => &r.actor_id,
            Event::Episode(ep) => &ep.actor_id,
            Event::Alive { actor, .. } => actor,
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
                                tracing::info!("actor {} joined from {} ({} × {})", h.actor_id, h.host, h.num_envs, h.env_id)
                            });
                        }
                        self.actors.entry(h.actor_id.clone()).or_insert_with(ActorInfo::new).alive = true;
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
                match ep.eval_request {
                    Some(id) => {
                        if let Some(e) = self.evals.get_mut(&id) {
                            e.episodes.push(ep);
                        }
                    }
                    None => self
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
        }
    }

    /// Counts the episodes played by versions up to `version`.
    fn count_episodes(&mut self, version: u64) {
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

    fn recent_return(&self) -> Option<f64> {
        (!self.recent_returns.is_empty())
            .then(|| self.recent_returns.iter().sum::<f64>() / self.recent_returns.len() as f64)
    }

    /// Asks one live actor to evaluate πi of `version`; results arrive as events.
    async fn request_eval(&mut self, version: u64, global_step: u64) -> Result<Option<u64>> {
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
    async fn reassign_evals(&mut self, actor: &str) -> Result<()> {
        let ids: Vec<u64> = self.evals.iter().filter(|(_, e)| e.target == actor).map(|(id, _)| *id).collect();
        for id in ids {
            if let Some(e) = self.evals.remove(&id) {
                if let Some(new) = self.request_eval(e.version, e.global_step).await? {
                    self.progress.suspend(|| tracing::info!("evaluation {id} of v{} asked again as {new} (actor {actor} flapped)", e.version));
                }
            }
        }
        Ok(())
    }

    /// Evaluations whose episodes are all in.
    fn finished_evals(&mut self) -> Vec<EvalResult> {
        let need = self.cfg.eval.episodes as usize;
        let done: Vec<u64> = self.evals.iter().filter(|(_, e)| e.episodes.len() >= need).map(|(id, _)| *id).collect();
        done.into_iter()
            .filter_map(|id| self.evals.remove(&id))
            .map(|mut e| {
                e.episodes.truncate(need);
                EvalResult::from_episodes(e.version, e.global_step, &e.episodes)
            })
            .collect()
    }
}

/// Marker error for Ctrl-C, so the CLI can exit 130 after a clean shutdown.
#[derive(Debug, thiserror::Error)]
#[error("interrupted")]
pub struct Interrupted;

/// Trains per `cfg`; with `resume`, continues from the newest checkpoint in the run folder.
pub async fn train(cfg: Config, resume: bool, overwrite: bool) -> Result<Summary> {
    cfg.validate()?;
    if let (Method::M3, Some(path)) = (cfg.run.method, cfg.gail.demos.as_deref()) {
        // Fail before any actor starts; the dimensions are checked once the spaces are known.
        crate::demos::Demos::load(path, Some(&cfg.env.id))?;
    }
    let run_dir = cfg.run_dir();
    if !resume && (run_dir.join("metrics.jsonl").exists() || run_dir.join("checkpoints").exists()) {
        if !overwrite {
            bail!(
                "{} already holds a run: continue it with --resume {0}, replace it with --overwrite, or pick another --name / --run-dir",
                run_dir.display()
            );
        }
        std::fs::remove_dir_all(&run_dir).with_context(|| format!("clearing {}", run_dir.display()))?;
    }
    std::fs::create_dir_all(&run_dir).with_context(|| format!("creating {}", run_dir.display()))?;
    std::fs::write(run_dir.join("config.toml"), toml::to_string_pretty(&cfg)?)?;

    let restored = if resume {
        let leftovers = checkpoint::remove_leftovers(&run_dir)?;
        if leftovers > 0 {
            tracing::warn!("removed {leftovers} unfinished checkpoint write(s) from {} (a learner killed while saving)", run_dir.join("checkpoints").display());
        }
        let dir = checkpoint::latest(&run_dir)?
            .with_context(|| format!("--resume: no checkpoint in {}", run_dir.join("checkpoints").display()))?;
        let (algo, state) = checkpoint::load(&dir, &cfg)?;
        if state.global_step >= cfg.run.total_steps {
            bail!(
                "{} has already trained {} of run.total_steps = {}: raise --total-steps to continue it",
                run_dir.display(), state.global_step, cfg.run.total_steps
            );
        }
        for file in ["metrics.jsonl", "batches.jsonl", "snapshots.jsonl"] {
            crate::metrics::truncate_after(&run_dir, file, state.iteration)?;
        }
        tracing::info!("resuming from {} (iteration {}, version {}, step {})", dir.display(), state.iteration, state.version, state.global_step);
        Some((algo, state))
    } else {
        None
    };

    let interrupt = signal(SignalKind::interrupt()).context("installing the SIGINT handler")?;
    let terminate = signal(SignalKind::terminate()).context("installing the SIGTERM handler")?;
    let session = transport::open(&cfg.transport).await?;
    // While this token lives, actors know this learner is up; when one reappears after going
    // away, they fetch its weights anew (a resumed learner restarts at its checkpoint's version).
    let _learner_token = session
        .liveliness()
        .declare_token(keys::learner(&cfg.run.name))
        .await
        .map_err(|e| anyhow::anyhow!("declaring the learner's liveliness token: {e}"))?;
    let counters = Arc::new(Counters::default());
    let ingest = ingest::start(&session, &cfg.run.name, counters.clone(), ingest::QUEUE_BUDGET).await?;
    let current = Arc::new(RwLock::new(Arc::new(Vec::new())));
    let serve_task = tokio::spawn(serve_weights(session.clone(), keys::weights(&cfg.run.name), current.clone()));
    let out = Outbox {
        weights: transport::reliable_publisher(&session, keys::weights(&cfg.run.name)).await?,
        control: transport::reliable_publisher(&session, keys::control(&cfg.run.name)).await?,
        current,
    };

    let local = if cfg.actors.local > 0 {
        let launch = supervisor::Launch {
            python: supervisor::find_python(cfg.actors.python.as_deref()),
            env_id: cfg.env.id.clone(),
            num_envs: cfg.rollout.envs_per_actor,
            connect: loopback_endpoint(&cfg.transport.listen)?,
            run: cfg.run.name.clone(),
            seed: cfg.run.seed,
            log_dir: run_dir.join("actors"),
        };
        Some(LocalActors::start(cfg.actors.local, &launch)?)
    } else {
        None
    };

    let progress = ProgressBar::new(cfg.run.total_steps);
    progress.set_style(
        ProgressStyle::with_template("{spinner} [{elapsed_precise}] {bar:30} {pos}/{len} steps  {msg}")
            .expect("static template"),
    );
    let mut lp = Loop {
        cfg: cfg.clone(),
        session: session.clone(),
        run_dir: run_dir.clone(),
        ingest,
        out,
        counters,
        actors: BTreeMap::new(),
        pending_episodes: BTreeMap::new(),
        recent_returns: VecDeque::new(),
        recent_successes: VecDeque::new(),
        recent_lengths: VecDeque::new(),
        episodes_total: 0,
        evals: BTreeMap::new(),
        next_eval_id: 0,
        last_event: Instant::now(),
        progress,
        selector: None,
        interrupt,
        terminate,
    };
    let result = run_loop(&mut lp, restored).await;
    lp.progress.finish_and_clear();
    // Tell remote actors to stop whatever happened; local ones are ended by their supervisor.
    let _ = lp.out.control(None, Command::Stop).await;
    if let Some(local) = local {
        local.shutdown().await;
    }
    serve_task.abort();
    let _ = session.close().await;
    result
}

/// Local actors reach a wildcard listener through loopback.
fn loopback_endpoint(listen: &[String]) -> Result<String> {
    let first = listen.first().context("--local-actors needs a TCP listen endpoint")?;
    let rest = first.strip_prefix("tcp/").context("--local-actors needs a tcp/ listen endpoint")?;
    let port = rest.rsplit(':').next().context("listen endpoint has no port")?;
    Ok(format!("tcp/127.0.0.1:{port}"))
}

async fn run_loop(lp: &mut Loop, restored: Option<(Algo, TrainState)>) -> Result<Summary> {
    let cfg = lp.cfg.clone();
    let started = Instant::now();
    let plan = RolloutPlan { steps_per_chunk: cfg.rollout.steps_per_chunk()?, sync: cfg.rollout.mode == Mode::Sync };
    let tick = Duration::from_millis(500);

    // The run's spaces come from a checkpoint or from the first acceptable Hello.
    let (mut algo, mut state) = match restored {
        Some(r) => r,
        None => {
            let hello = loop {
                if let Some(e) = lp.next_event(tick).await? {
                    if let Event::Hello(h) = e {
                        if check_hello(&cfg, None, &h).is_ok() {
                            lp.handle(Event::Hello(h.clone()), None).await?;
                            break h;
                        }
                        lp.handle(Event::Hello(h), None).await?;
                    } else {
                        lp.handle(e, None).await?;
                    }
                }
            };
            let spaces = Spaces {
                env_id: hello.env_id.clone(),
                obs_dim: hello.obs_dim as usize,
                act_dim: hello.act_dim as usize,
                act_low: hello.act_low.clone(),
                act_high: hello.act_high.clone(),
            };
            let algo = Algo::new(&cfg, spaces.clone())?;
            let state = TrainState::new(spaces, algo.obs_norm.clone());
            (algo, state)
        }
    };
    lp.progress.set_position(state.global_step);
    let mut metrics = MetricsWriter::open(&lp.run_dir)?;
    let num_iterations = cfg.num_iterations();
    let wall_before = state.wall_s;
    let start_step = state.global_step;
    let snapshot_states = if cfg.snapshots.every_iterations > 0 {
        Some(cfg.snapshots.grid(algo.spaces.obs_dim).context("snapshots")?)
    } else {
        None
    };

    while state.global_step < cfg.run.total_steps {
        let v = state.version;
        lp.out.publish_weights(v, encode(&algo.weights(v, plan.clone()))).await?;
        let collect_start = Instant::now();

        // Collect the batch for version v.
        let mut chunks: BTreeMap<String, Vec<Rollout>> = BTreeMap::new();
        let mut steps = 0u64;
        let mut last_chunk = Instant::now();
        loop {
            let ready = steps >= cfg.rollout.batch_steps
                || (steps > 0 && plan.sync && last_chunk.elapsed() > Duration::from_secs(5) && {
                    // Partial batch: every live registered actor has delivered (some died).
                    lp.actors.iter().filter(|(_, a)| a.alive).all(|(id, _)| chunks.contains_key(id))
                });
            if ready {
                break;
            }
            lp.send_resyncs(v, &chunks).await?;
            let Some(event) = lp.next_event(tick).await? else {
                update_progress(lp, &state, started, start_step);
                continue;
            };
            let Some(r) = lp.handle(event, Some(&algo.spaces)).await? else { continue };
            let spaces = (algo.spaces.obs_dim, algo.spaces.act_dim);
            if !lp.actors.contains_key(&r.actor_id) {
                // Only an actor whose Hello was accepted may fill a share of the batch: a valid
                // certificate alone must not let a client train the policy on its data.
                Counters::bump(&lp.counters.refused, 1);
                continue;
            }
            let admitted = admit_chunk(&lp.counters, spaces, v, &r, cfg.rollout.mode, cfg.rollout.max_policy_lag);
            lp.chunk_outcome(&r.actor_id, admitted, r.policy_version < v);
            if !admitted {
                continue;
            }
            let entry = chunks.entry(r.actor_id.clone()).or_default();
            if plan.sync && !entry.is_empty() {
                Counters::bump(&lp.counters.stale, 1); // a second chunk of one version in sync mode
                continue;
            }
            steps += (r.t * r.k) as u64;
            entry.push(r);
            last_chunk = Instant::now();
        }
        let collect_s = collect_start.elapsed().as_secs_f64();
        lp.count_episodes(v);

        // Fixed order (actor id, then arrival) makes a sync run reproducible from its seed.
        let ordered: Vec<Rollout> = chunks.into_values().flatten().collect();
        let batch = Batch::assemble(&ordered, v);
        let trained = trained_chunks(&ordered);
        drop(ordered);
        let progress = state.iteration as f64 / num_iterations as f64;
        let update_start = Instant::now();
        let (returned, stats) = tokio::task::spawn_blocking(move || {
            let stats = algo.update(&batch, v, progress);
            (algo, stats)
        })
        .await
        .context("update thread panicked")?;
        algo = returned;
        let stats = stats.with_context(|| format!("update of iteration {}", state.iteration + 1))?;
        let update_s = update_start.elapsed().as_secs_f64();

        state.iteration += 1;
        state.version += 1;
        state.global_step += stats.batch_steps as u64;
        state.wall_s = wall_before + started.elapsed().as_secs_f64();
        let share = stats.selector.exploit_share;
        let stop_share = cfg.selector.stop_exploit_share.filter(|_| algo.explore.is_some());
        state.exploit_streak = if stop_share.is_some_and(|t| share >= t) { state.exploit_streak + 1 } else { 0 };

        let mut row = Map::new();
        row.insert("iteration".into(), json!(state.iteration));
        row.insert("global_step".into(), json!(state.global_step));
        row.insert("policy_version".into(), json!(state.version));
        row.insert("wall_s".into(), json!(state.wall_s));
        row.insert("time/collect_s".into(), json!(collect_s));
        row.insert("time/update_s".into(), json!(update_s));
        row.insert("time/sps".into(), json!(stats.batch_steps as f64 / (collect_s + update_s)));
        row.insert("charts/episodes".into(), json!(lp.episodes_total));
        if let Some(r) = lp.recent_return() {
            row.insert("charts/episodic_return".into(), json!(r));
            let l = lp.recent_lengths.iter().map(|&l| l as f64).sum::<f64>() / lp.recent_lengths.len() as f64;
            row.insert("charts/episodic_length".into(), json!(l));
        }
        if !lp.recent_successes.is_empty() {
            let n = lp.recent_successes.len() as f64;
            row.insert("charts/success_rate".into(), json!(lp.recent_successes.iter().filter(|&&s| s).count() as f64 / n));
        }
        for (k, x) in stats.scalars() {
            row.insert(k, if x.is_finite() { json!(x) } else { Value::Null });
        }
        ingest::metrics(&lp.counters, &lp.ingest.queue, &mut row);
        for ev in lp.finished_evals() {
            row.insert("eval/return_mean".into(), json!(ev.summary.mean));
            row.insert("eval/return_min".into(), json!(ev.summary.returns.iter().copied().fold(f64::INFINITY, f64::min)));
            row.insert("eval/global_step".into(), json!(ev.global_step));
            row.insert("eval/return_std".into(), json!(ev.summary.std));
            row.insert("eval/policy_version".into(), json!(ev.policy_version));
            if let Some(s) = ev.summary.success_rate {
                row.insert("eval/success_rate".into(), json!(s));
            }
        }
        metrics.record(&row)?;
        metrics.record_batch(state.iteration, v, trained)?;
        if let Some(states) = &snapshot_states {
            if state.iteration % cfg.snapshots.every_iterations == 0 || state.iteration == 1 {
                write_snapshot(&lp.run_dir, &algo, states, &state)?;
            }
        }
        lp.selector = algo.explore.is_some().then_some((share, stats.selector.kl_mean));
        update_progress(lp, &state, started, start_step);

        let stop_early = state.exploit_streak >= cfg.selector.stop_iterations && stop_share.is_some();
        if stop_early {
            lp.progress.suspend(|| {
                tracing::info!(
                    "stopping early at step {}: exploit share ≥ {} for {} iterations (selector.stop_exploit_share)",
                    state.global_step, stop_share.unwrap_or_default(), state.exploit_streak
                )
            });
        }
        let last = state.global_step >= cfg.run.total_steps || stop_early;
        if cfg.checkpoint.every_iterations > 0 && state.iteration % cfg.checkpoint.every_iterations == 0 && !last {
            checkpoint::save(&lp.run_dir, &algo, &state, cfg.checkpoint.keep)?;
        }
        if cfg.eval.every_iterations > 0 && state.iteration % cfg.eval.every_iterations == 0 && !last {
            // Results arrive while training goes on; the version is the one about to be published.
            lp.request_eval(state.version, state.global_step).await?;
        }
        if stop_early {
            break;
        }
    }

    // Final weights, checkpoint, export, evaluation.
    let final_weights = encode(&algo.weights(state.version, plan.clone()));
    lp.out.publish_weights(state.version, final_weights).await?;
    checkpoint::save(&lp.run_dir, &algo, &state, cfg.checkpoint.keep)?;
    checkpoint::export_policy(&lp.run_dir, &algo, state.version, state.global_step)?;
    let eval = final_eval(lp, &state).await?;
    Ok(Summary {
        run_dir: lp.run_dir.clone(),
        iterations: state.iteration,
        global_step: state.global_step,
        wall_s: wall_before + started.elapsed().as_secs_f64(),
        eval,
    })
}

/// Appends one line to `snapshots.jsonl`: the policies over the configured grid after this
/// iteration's update.
fn write_snapshot(run_dir: &std::path::Path, algo: &Algo, states: &[f32], state: &TrainState) -> Result<()> {
    use std::io::Write;
    let mut v = algo.snapshot(states).context("policy snapshot")?;
    v["iteration"] = json!(state.iteration);
    v["global_step"] = json!(state.global_step);
    v["policy_version"] = json!(state.version);
    let path = run_dir.join("snapshots.jsonl");
    let mut f = std::fs::OpenOptions::new().create(true).append(true).open(&path).with_context(|| format!("opening {}", path.display()))?;
    writeln!(f, "{v}").with_context(|| format!("writing {}", path.display()))
}

async fn final_eval(lp: &mut Loop, state: &TrainState) -> Result<Option<EvalResult>> {
    if lp.request_eval(state.version, state.global_step).await?.is_none() {
        tracing::warn!("no live actor for the final evaluation");
        return Ok(None);
    }
    lp.progress.set_message(format!("evaluating πi v{} ({} episodes)", state.version, lp.cfg.eval.episodes));
    let deadline = Instant::now() + Duration::from_secs(lp.cfg.eval.timeout_s);
    loop {
        let done: Vec<EvalResult> = lp.finished_evals();
        if let Some(ev) = done.into_iter().find(|e| e.policy_version == state.version) {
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

fn update_progress(lp: &Loop, state: &TrainState, started: Instant, start_step: u64) {
    lp.progress.set_position(state.global_step.min(lp.cfg.run.total_steps));
    let elapsed = started.elapsed().as_secs_f64().max(1e-9);
    let sps = (state.global_step - start_step) as f64 / elapsed;
    let live = lp.actors.values().filter(|a| a.alive).count();
    let ret = lp.recent_return().map(|r| format!("{r:.1}")).unwrap_or_else(|| "-".into());
    let selector = lp.selector.map(|(s, d)| format!("  exploit {:.0}%  D {d:.3}", 100.0 * s)).unwrap_or_default();
    lp.progress.set_message(format!("it {}  SPS {sps:.0}  return {ret}{selector}  actors {live}", state.iteration));
}
