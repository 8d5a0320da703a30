//! Start and end of a run: the run folder (fresh, replaced, or resumed from its newest
//! checkpoint), the zenoh session with the learner's token, ingest, the weights publisher and
//! queryable, local actors; and the orderly stop whatever the run's outcome.

use std::collections::{BTreeMap, VecDeque};
use std::path::{Path, PathBuf};
use std::sync::{Arc, RwLock};
use std::time::Instant;

use anyhow::{bail, Context, Result};
use indicatif::{ProgressBar, ProgressStyle};
use tokio::signal::unix::{signal, SignalKind};
use valex_protocol::{keys, Command, Method};

use super::checkpoint::{self, TrainState};
use super::events::{serve_weights, Loop, Outbox};
use super::metrics;
use super::supervisor::{self, LocalActors};
use crate::config::Config;
use crate::method::demos::Demos;
use crate::method::Algo;
use crate::net::counters::Counters;
use crate::net::{ingest, transport};

/// Checks what can fail before any actor starts, then prepares the run folder: refuses to
/// train over another run unless `overwrite`, writes the resolved `config.toml`, and with
/// `resume` restores the newest checkpoint (the metrics files cut back to it).
pub(super) fn prepare(cfg: &Config, resume: bool, overwrite: bool) -> Result<(PathBuf, Option<(Algo, TrainState)>)> {
    cfg.validate()?;
    if let (Method::M3, Some(path)) = (cfg.run.method, cfg.gail.demos.as_deref()) {
        // Fail before any actor starts; the dimensions are checked once the spaces are known.
        Demos::load(path, Some(&cfg.env.id))?;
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
    std::fs::write(run_dir.join("config.toml"), toml::to_string_pretty(cfg)?)?;
    let restored = if resume { Some(restore(cfg, &run_dir)?) } else { None };
    Ok((run_dir, restored))
}

fn restore(cfg: &Config, run_dir: &Path) -> Result<(Algo, TrainState)> {
    let leftovers = checkpoint::remove_leftovers(run_dir)?;
    if leftovers > 0 {
        tracing::warn!(
            "removed {leftovers} unfinished checkpoint write(s) from {} (a learner killed while saving)",
            run_dir.join("checkpoints").display()
        );
    }
    let dir = checkpoint::latest(run_dir)?
        .with_context(|| format!("--resume: no checkpoint in {}", run_dir.join("checkpoints").display()))?;
    let (algo, state) = checkpoint::load(&dir, cfg)?;
    if state.global_step >= cfg.run.total_steps {
        bail!(
            "{} has already trained {} of run.total_steps = {}: raise --total-steps to continue it",
            run_dir.display(),
            state.global_step,
            cfg.run.total_steps
        );
    }
    for file in ["metrics.jsonl", "batches.jsonl", "snapshots.jsonl", "visits.jsonl"] {
        metrics::truncate_after(run_dir, file, state.iteration)?;
    }
    tracing::info!(
        "resuming from {} (iteration {}, version {}, step {})",
        dir.display(),
        state.iteration,
        state.version,
        state.global_step
    );
    Ok((algo, state))
}

/// What runs beside the loop and is stopped after it.
pub(super) struct Services {
    session: zenoh::Session,
    serve_task: tokio::task::JoinHandle<Result<()>>,
    local: Option<LocalActors>,
    /// While this token lives, actors know this learner is up; when one reappears after going
    /// away, they fetch its weights anew (a resumed learner restarts at its checkpoint's version).
    _learner_token: zenoh::liveliness::LivelinessToken,
}

/// Opens the session and everything the loop talks through, and starts the local actors.
pub(super) async fn start(cfg: &Config, run_dir: &Path) -> Result<(Loop, Services)> {
    let interrupt = signal(SignalKind::interrupt()).context("installing the SIGINT handler")?;
    let terminate = signal(SignalKind::terminate()).context("installing the SIGTERM handler")?;
    let session = transport::open(&cfg.transport).await?;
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
    let local = start_local_actors(cfg, run_dir)?;
    let progress = ProgressBar::new(cfg.run.total_steps);
    progress.set_style(
        ProgressStyle::with_template("{spinner} [{elapsed_precise}] {bar:30} {pos}/{len} steps  {msg}")
            .expect("static template"),
    );
    let lp = Loop {
        cfg: cfg.clone(),
        session: session.clone(),
        run_dir: run_dir.to_path_buf(),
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
        guard: Default::default(),
        interrupt,
        terminate,
    };
    Ok((lp, Services { session, serve_task, local, _learner_token }))
}

fn start_local_actors(cfg: &Config, run_dir: &Path) -> Result<Option<LocalActors>> {
    if cfg.actors.local == 0 {
        return Ok(None);
    }
    let launch = supervisor::Launch {
        python: supervisor::find_python(cfg.actors.python.as_deref()),
        env_id: cfg.env.id.clone(),
        backend: cfg.env.backend.name(),
        num_envs: cfg.rollout.envs_per_actor,
        connect: loopback_endpoint(&cfg.transport.listen)?,
        run: cfg.run.name.clone(),
        seed: cfg.run.seed,
        log_dir: run_dir.join("actors"),
    };
    Ok(Some(LocalActors::start(cfg.actors.local, &launch)?))
}

/// Local actors reach a wildcard listener through loopback.
fn loopback_endpoint(listen: &[String]) -> Result<String> {
    let first = listen.first().context("--local-actors needs a TCP listen endpoint")?;
    let rest = first.strip_prefix("tcp/").context("--local-actors needs a tcp/ listen endpoint")?;
    let port = rest.rsplit(':').next().context("listen endpoint has no port")?;
    Ok(format!("tcp/127.0.0.1:{port}"))
}

/// Stops what [`start`] started, whatever the loop's outcome: remote actors are told to stop,
/// local ones are ended by their supervisor.
pub(super) async fn stop(lp: Loop, services: Services) {
    lp.progress.finish_and_clear();
    let _ = lp.out.control(None, Command::Stop).await;
    if let Some(local) = services.local {
        local.shutdown().await;
    }
    services.serve_task.abort();
    let _ = services.session.close().await;
}
