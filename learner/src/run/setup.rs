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
    let restored = if resume { restore(cfg, &run_dir)? } else { None };
    // Only now: a resume that fails leaves the run's own config.toml as it was.
    write_config(&run_dir, cfg)?;
    Ok((run_dir, restored))
}

/// Writes the run's resolved `config.toml`.
pub(super) fn write_config(run_dir: &Path, cfg: &Config) -> Result<()> {
    let path = run_dir.join("config.toml");
    std::fs::write(&path, toml::to_string_pretty(cfg)?).with_context(|| format!("writing {}", path.display()))
}

/// Once the run's spaces are known: the resolved `config.toml` records their observation
/// layout as `[env] obs_layout` (the one a resumed run then requires), if the config left it unset.
pub(super) fn record_layout(lp: &mut Loop, layout: &str) -> Result<()> {
    if lp.cfg.env.obs_layout.is_none() {
        lp.cfg.env.obs_layout = Some(layout.to_string());
        write_config(&lp.run_dir, &lp.cfg)?;
    }
    Ok(())
}

/// The newest checkpoint that loads (older ones when newer are unreadable); `None` when the run
/// has none, so that it starts afresh: a learner killed before its first checkpoint was complete
/// (only `.tmp-*` left) is then restarted, not refused for ever by a supervisor that resumes.
fn restore(cfg: &Config, run_dir: &Path) -> Result<Option<(Algo, TrainState)>> {
    let leftovers = checkpoint::remove_leftovers(run_dir)?;
    if leftovers > 0 {
        tracing::warn!(
            "removed {leftovers} unfinished checkpoint write(s) from {} (a learner killed while saving)",
            run_dir.join("checkpoints").display()
        );
    }
    let Some((dir, algo, state)) = checkpoint::load_newest(run_dir, cfg)? else {
        tracing::warn!(
            "--resume: no complete checkpoint in {}: starting afresh",
            run_dir.join("checkpoints").display()
        );
        for file in ["metrics.jsonl", "batches.jsonl", "snapshots.jsonl", "visits.jsonl"] {
            metrics::truncate_after(run_dir, file, 0)?;
        }
        return Ok(None);
    };
    if state.global_step >= cfg.run.total_steps {
        // A run killed between its last checkpoint and eval.json keeps what it trained: the
        // loop has nothing left to do, and finish() evaluates the checkpoint's policy.
        if run_dir.join("eval.json").exists() {
            bail!(
                "{} has already trained {} of run.total_steps = {} and has its final evaluation: raise \
                 --total-steps to continue it",
                run_dir.display(),
                state.global_step,
                cfg.run.total_steps
            );
        }
        tracing::info!(
            "{} has trained {} of run.total_steps = {} but lacks its final evaluation: evaluating {}",
            run_dir.display(),
            state.global_step,
            cfg.run.total_steps,
            dir.display()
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
    Ok(Some((algo, state)))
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
        deferred: Vec::new(),
        published: 0,
        evaluated: VecDeque::new(),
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::method::Spaces;
    use crate::rl::batch::Batch;
    use valex_protocol::Rollout;

    fn config(dir: &Path, total_steps: u64) -> Config {
        let mut c = Config::parse(&format!(
            "[run]\nname = \"resume\"\nmethod = \"m1\"\nseed = 3\ntotal_steps = {total_steps}\n[env]\nid = \"Test-v0\"\n\
             [ppo]\nnum_minibatches = 2\nupdate_epochs = 1\nhidden = [4]\n"
        ))
        .unwrap();
        c.run.dir = Some(dir.to_path_buf());
        c
    }

    fn spaces() -> Spaces {
        Spaces {
            env_id: "Test-v0".into(),
            obs_dim: 2,
            obs_layout: String::new(),
            act_dim: 1,
            act_low: vec![-1.0],
            act_high: vec![1.0],
        }
    }

    /// A run folder with one checkpoint at step 32 (iteration 1) and a metrics row for it.
    fn trained_run(dir: &Path) -> Config {
        let cfg = config(dir, 32);
        let (t, k) = (16usize, 2usize);
        let r = Rollout {
            actor_id: "a0".into(),
            policy_version: 0,
            chunk_seq: 0,
            t: t as u32,
            k: k as u32,
            obs_dim: 2,
            act_dim: 1,
            obs: (0..(t + 1) * k * 2).map(|i| (i % 7) as f32 / 7.0).collect(),
            actions: (0..t * k).map(|i| (i % 5) as f32 / 5.0 - 0.5).collect(),
            behavior_logp: vec![-1.0; t * k],
            selected: vec![0; t * k],
            kl: vec![0.0; t * k],
            rewards: (0..t * k).map(|i| (i % 3) as f32).collect(),
            terminated: vec![0; t * k],
            truncated: vec![0; t * k],
            final_obs: vec![0.0; 2],
        };
        let mut algo = Algo::new(&cfg, spaces()).unwrap();
        algo.update(&Batch::assemble(std::slice::from_ref(&r), 0), 0, 0.0).unwrap();
        let state = TrainState { iteration: 1, version: 1, global_step: 32, ..TrainState::new(spaces()) };
        prepare(&cfg, false, true).unwrap();
        checkpoint::save(dir, &algo, &state, 3).unwrap();
        std::fs::write(dir.join("metrics.jsonl"), "{\"iteration\":1}\n").unwrap();
        cfg
    }

    fn tmp(tag: &str) -> PathBuf {
        let dir = std::env::temp_dir().join(format!("valex-setup-{tag}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        dir
    }

    /// Before: `--resume` at the step budget was refused although eval.json was missing, and
    /// `valex experiment` then deleted the run and trained it again from nothing.
    #[test]
    fn a_run_that_lacks_only_its_final_evaluation_resumes_to_evaluate() {
        let dir = tmp("final");
        let cfg = trained_run(&dir);
        let (_, restored) = prepare(&cfg, true, false).unwrap();
        assert_eq!(restored.expect("restored").1.global_step, 32);
        std::fs::write(dir.join("eval.json"), "{}").unwrap();
        let e = format!("{:#}", prepare(&cfg, true, false).err().expect("a finished run resumed"));
        assert!(e.contains("has its final evaluation") && e.contains("--total-steps"), "{e}");
        std::fs::remove_dir_all(&dir).unwrap();
    }

    /// Before: config.toml was rewritten before the restore, so a `--config X --resume DIR` that
    /// failed (here: another env) left DIR describing a run it does not hold.
    #[test]
    fn a_failed_resume_leaves_config_toml_as_it_was() {
        let dir = tmp("config");
        trained_run(&dir);
        let before = std::fs::read_to_string(dir.join("config.toml")).unwrap();
        let mut other = config(&dir, 64);
        other.env.id = "Other-v0".into();
        let e = format!("{:#}", prepare(&other, true, false).err().expect("a checkpoint of another env loaded"));
        assert!(e.contains("Test-v0") && e.contains("Other-v0"), "{e}");
        assert_eq!(std::fs::read_to_string(dir.join("config.toml")).unwrap(), before);
        std::fs::remove_dir_all(&dir).unwrap();
    }

    /// Before: with only `.tmp-*` in checkpoints/ the restore removed them and then failed with
    /// "no checkpoint", so a supervisor that always passes --resume restarted it for ever.
    #[test]
    fn a_resume_with_only_unfinished_writes_starts_afresh() {
        let dir = tmp("fresh");
        let cfg = config(&dir, 64);
        std::fs::create_dir_all(dir.join("checkpoints/.tmp-00000002-99")).unwrap();
        std::fs::write(dir.join("metrics.jsonl"), "{\"iteration\":1}\n{\"iteration\":2}\n").unwrap();
        let (_, restored) = prepare(&cfg, true, false).unwrap();
        assert!(restored.is_none(), "nothing to restore: a fresh start");
        assert!(!dir.join("checkpoints/.tmp-00000002-99").exists());
        assert_eq!(std::fs::read_to_string(dir.join("metrics.jsonl")).unwrap(), "", "the old rows would repeat");
        assert!(dir.join("config.toml").exists());
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
