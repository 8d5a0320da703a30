//! `--local-actors N`: actor programs started from the project's Python environment on
//! loopback, restarted with backoff when one dies, and ended with the learner. Each is its own
//! program (zenoh sessions and `fork` do not mix), logging to `runs/<name>/actors/<id>.log`.

use std::path::{Path, PathBuf};
use std::process::Stdio;
use std::time::Duration;

use anyhow::{Context, Result};
use tokio::process::Command;
use tokio::sync::watch;
use tokio::task::JoinHandle;

/// What every local actor is started with.
#[derive(Debug, Clone)]
pub struct Launch {
    pub python: PathBuf,
    pub env_id: String,
    /// `--backend` of the actor: gymnasium or envpool.
    pub backend: &'static str,
    pub num_envs: u32,
    pub connect: String,
    pub run: String,
    pub seed: u64,
    pub log_dir: PathBuf,
}

/// The interpreter for local actors: the configured one, else `.venv/bin/python` in the working
/// directory, else `python3` on PATH.
pub fn find_python(configured: Option<&Path>) -> PathBuf {
    if let Some(p) = configured {
        return p.to_path_buf();
    }
    if let Ok(p) = std::env::var("VALEX_PYTHON") {
        return PathBuf::from(p);
    }
    let venv = PathBuf::from(".venv/bin/python");
    if venv.exists() {
        return venv;
    }
    PathBuf::from("python3")
}

/// Actor i's seed: far enough apart that its K env seeds (seed + k) never overlap another's.
pub fn actor_seed(run_seed: u64, i: u32) -> u64 {
    run_seed.wrapping_mul(1_000_003).wrapping_add(10_000 * (i as u64 + 1))
}

pub fn actor_id(i: u32) -> String {
    format!("actor-{i}")
}

pub struct LocalActors {
    stop: watch::Sender<bool>,
    tasks: Vec<JoinHandle<()>>,
}

impl LocalActors {
    pub fn start(n: u32, launch: &Launch) -> Result<LocalActors> {
        std::fs::create_dir_all(&launch.log_dir).with_context(|| format!("creating {}", launch.log_dir.display()))?;
        let (stop, _) = watch::channel(false);
        let tasks = (0..n).map(|i| tokio::spawn(supervise(i, launch.clone(), stop.subscribe()))).collect();
        Ok(LocalActors { stop, tasks })
    }

    /// Ends every actor (SIGKILL via kill_on_drop after SIGTERM had its chance) and waits.
    pub async fn shutdown(self) {
        let _ = self.stop.send(true);
        for t in self.tasks {
            let _ = t.await;
        }
    }
}

async fn supervise(i: u32, l: Launch, mut stop: watch::Receiver<bool>) {
    let id = actor_id(i);
    let mut backoff = Duration::from_millis(500);
    loop {
        let log = match std::fs::OpenOptions::new().create(true).append(true).open(l.log_dir.join(format!("{id}.log")))
        {
            Ok(f) => f,
            Err(e) => {
                tracing::error!("{id}: cannot open its log file: {e}");
                return;
            }
        };
        let err = log.try_clone().ok();
        let mut cmd = Command::new(&l.python);
        cmd.args(["-m", "valex.actor", "--env", &l.env_id, "--num-envs", &l.num_envs.to_string()])
            .args(["--backend", l.backend])
            .args(["--connect", &l.connect, "--run", &l.run, "--actor-id", &id])
            .args(["--seed", &actor_seed(l.seed, i).to_string()])
            .stdin(Stdio::null())
            .stdout(Stdio::from(log))
            .stderr(err.map(Stdio::from).unwrap_or_else(Stdio::null))
            .kill_on_drop(true);
        let started = std::time::Instant::now();
        let mut child = match cmd.spawn() {
            Ok(c) => c,
            Err(e) => {
                tracing::error!(
                    "{id}: cannot start {} -m valex.actor: {e} (is the .venv set up? scripts/setup.sh)",
                    l.python.display()
                );
                return;
            }
        };
        tracing::info!("{id}: started (pid {:?})", child.id());
        tokio::select! {
            status = child.wait() => {
                if *stop.borrow() {
                    return;
                }
                match status {
                    Ok(s) if s.success() => { tracing::info!("{id}: exited"); return; }
                    Ok(s) if s.code() == Some(3) => {
                        tracing::error!("{id}: refused by the learner (see {}); not restarting", l.log_dir.join(format!("{id}.log")).display());
                        return;
                    }
                    Ok(s) => tracing::warn!("{id}: died ({s}); restarting in {backoff:?}"),
                    Err(e) => tracing::warn!("{id}: wait failed ({e}); restarting in {backoff:?}"),
                }
            }
            _ = stop.changed() => {
                terminate(&mut child).await;
                return;
            }
        }
        if started.elapsed() > Duration::from_secs(60) {
            backoff = Duration::from_millis(500);
        }
        tokio::select! {
            _ = tokio::time::sleep(backoff) => {}
            _ = stop.changed() => return,
        }
        backoff = (backoff * 2).min(Duration::from_secs(30));
    }
}

/// SIGTERM (the actor exits cleanly), then SIGKILL after 5 s.
async fn terminate(child: &mut tokio::process::Child) {
    if let Some(pid) = child.id() {
        // SAFETY: kill(2) on the pid of a child we spawned and have not yet reaped.
        unsafe { libc::kill(pid as i32, libc::SIGTERM) };
        if tokio::time::timeout(Duration::from_secs(5), child.wait()).await.is_ok() {
            return;
        }
    }
    let _ = child.kill().await;
}
