//! `valex-learner`: the command line. Everything it runs lives in the library.

use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Duration;

use anyhow::{Context, Result};
use clap::{Args, Parser, Subcommand};
use valex_learner::config::{Config, EnvBackend, Mode, TransportConfig};
use valex_learner::method::exported;
use valex_learner::net::{remote_env, transport};
use valex_learner::run;
use valex_learner::tools::{evaluate, probe, router, sink};
use valex_protocol::Method;

#[derive(Parser)]
#[command(
    name = "valex-learner",
    version,
    about = "valex learner: trains exploitation and exploration policies from actors over Zenoh"
)]
struct Cli {
    #[command(subcommand)]
    command: Cmd,
}

#[derive(Args)]
struct Net {
    /// Endpoint to listen on (repeatable), e.g. tcp/0.0.0.0:7447.
    #[arg(long, default_value = "tcp/127.0.0.1:7447")]
    listen: Vec<String>,
    /// Router endpoint to connect to (repeatable), for deployments with zenohd.
    #[arg(long)]
    connect: Vec<String>,
    /// Zenoh session mode: router (default), peer or client.
    #[arg(long, default_value = "router")]
    mode: String,
    /// A zenoh JSON5 config file (TLS, ACL, ...); the flags above override it.
    #[arg(long)]
    zenoh_config: Option<PathBuf>,
}

impl Net {
    fn config(self) -> TransportConfig {
        TransportConfig { mode: self.mode, listen: self.listen, connect: self.connect, zenoh_config: self.zenoh_config }
    }
}

#[derive(Args)]
struct TrainArgs {
    /// Experiment preset (TOML), e.g. configs/hopper-m1.toml.
    #[arg(long, required_unless_present = "resume")]
    config: Option<PathBuf>,
    /// Continue the run in this folder from its newest checkpoint (its config.toml unless --config).
    #[arg(long, value_name = "RUN_DIR")]
    resume: Option<PathBuf>,
    /// m1 = PPO on πi; m2 = + πe on the ICM reward and the Policy Selector; m3 = + GAIL (needs gail.demos).
    #[arg(long, value_enum)]
    method: Option<Method>,
    /// Run seed: network init, minibatch shuffles, and (with --local-actors) the actors' seeds.
    #[arg(long)]
    seed: Option<u64>,
    /// Environment steps to train for, all actors together.
    #[arg(long)]
    total_steps: Option<u64>,
    /// Run name (key namespace valex/<name>/..., default folder runs/<name>).
    #[arg(long)]
    name: Option<String>,
    /// Run folder (default runs/<name>).
    #[arg(long)]
    run_dir: Option<PathBuf>,
    /// Endpoint to listen on (repeatable); replaces the config's transport.listen.
    #[arg(long)]
    listen: Vec<String>,
    /// Router endpoint to connect to (repeatable); replaces transport.connect.
    #[arg(long)]
    connect: Vec<String>,
    /// Zenoh session mode: router (default: actors connect here), peer, or client (of a zenohd router).
    #[arg(long)]
    zenoh_mode: Option<String>,
    /// A zenoh JSON5 config file (TLS, ACL, ...), applied before the other transport settings.
    #[arg(long)]
    zenoh_config: Option<PathBuf>,
    /// Start N actor programs on loopback and share the batch among them.
    #[arg(long, value_name = "N")]
    local_actors: Option<u32>,
    /// Environments per actor (K).
    #[arg(long)]
    envs_per_actor: Option<u32>,
    /// What steps the actors' envs: gymnasium, or envpool (Hopper-v5, HalfCheetah-v5, Walker2d-v5).
    #[arg(long, value_enum)]
    env_backend: Option<EnvBackend>,
    /// sync: one chunk per actor per policy version, exact on-policy and reproducible;
    /// async: actors never wait, chunks up to rollout.max_policy_lag versions old are used.
    #[arg(long, value_enum)]
    rollout_mode: Option<Mode>,
    /// Merge a variant over the preset (repeatable, in order, before --set): configs/variants/NAME.toml
    /// (or variants/ beside the preset, or a .toml path), e.g. --variant recommended, --variant rnd_bonus.
    #[arg(long, value_name = "NAME")]
    variant: Vec<String>,
    /// Set any config key (repeatable), e.g. --set reward.normalize=false --set icm.eta=0.5;
    /// the value is TOML (quote strings: --set 'selector.policy_data="own"').
    #[arg(long = "set", value_name = "KEY=VALUE")]
    set: Vec<String>,
    /// Replace an existing run in the run folder instead of refusing to start.
    #[arg(long, conflicts_with = "resume")]
    overwrite: bool,
    /// Print the resolved config (the preset with its variants, --set and flags, checked) as the
    /// run's config.toml would hold it, and exit without training.
    #[arg(long)]
    print_config: bool,
}

#[derive(Subcommand)]
enum Cmd {
    /// Train: listen for actors (or start local ones), update, publish weights, evaluate, export.
    Train(TrainArgs),
    /// Evaluate an exported policy's mean action on an env served by `valex serve-env`; prints JSON.
    Eval(EvalArgs),
    /// Transport self-check: wait for one actor (`valex probe`), exchange Hello/Rollout/Weights.
    Probe {
        #[command(flatten)]
        net: Net,
        /// Run name: the key-expression namespace (valex/<run>/...).
        #[arg(long, default_value = "probe")]
        run: String,
        /// Seconds to wait for each message.
        #[arg(long, default_value_t = 30)]
        timeout: u64,
    },
    /// Ingest only, to measure a host: the run's receive path (decode, validate, bounded queue,
    /// chunk checks) without training; one JSON line of counters per second (bench/perf/ingest.py).
    Ingest {
        #[command(flatten)]
        net: Net,
        /// Run name: the key-expression namespace (valex/<run>/...).
        #[arg(long, default_value = "ingest")]
        run: String,
        /// Seconds to run.
        #[arg(long, default_value_t = 30.0)]
        duration: f64,
        /// Seconds at the start during which the queue is not drained, as during a long update.
        #[arg(long, default_value_t = 0.0)]
        stall: f64,
    },
    /// A zenoh router and nothing else, e.g. `router --zenoh-config router.json5 --listen
    /// tls/0.0.0.0:7447` (the config zenohd takes, deploy/zenoh/); stops on SIGINT / SIGTERM.
    Router {
        /// Endpoint to listen on (repeatable), e.g. tls/0.0.0.0:7447.
        #[arg(long, default_value = "tcp/127.0.0.1:7447")]
        listen: Vec<String>,
        /// Another router to mesh with (repeatable).
        #[arg(long)]
        connect: Vec<String>,
        /// The zenoh JSON5 config (TLS, access control), the file zenohd takes with -c.
        #[arg(long)]
        zenoh_config: Option<PathBuf>,
    },
}

#[derive(Args)]
struct EvalArgs {
    /// Policy folder the learner exported, runs/<name>/policy.
    #[arg(long)]
    policy: PathBuf,
    /// exploit = πi (default) or, for M2/M3 runs, explore = πe.
    #[arg(long, default_value = "exploit", value_parser = ["exploit", "explore"])]
    which: String,
    /// Name of the served env (`valex serve-env --name NAME`).
    #[arg(long, value_name = "NAME")]
    remote_env: String,
    /// Episodes to run, one after another.
    #[arg(long, default_value_t = 10)]
    episodes: usize,
    /// Seed of the first reset; later episodes continue the env's random stream (as `valex eval`).
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Env server (or router) endpoint (repeatable).
    #[arg(long, default_value = "tcp/127.0.0.1:7450")]
    connect: Vec<String>,
    /// Key namespace of the server (`valex serve-env --run`).
    #[arg(long, default_value = "envs")]
    run: String,
    /// Seconds to wait for each reply.
    #[arg(long, default_value_t = 10.0)]
    timeout: f64,
    /// A zenoh JSON5 config file (TLS, ...).
    #[arg(long)]
    zenoh_config: Option<PathBuf>,
    /// This client's name on the server (its key subtree; behind the ACL of
    /// deploy/zenoh/make-config.py, the client certificate's CN). Default: valex-learner-<pid>.
    #[arg(long)]
    client: Option<String>,
}

async fn eval(a: EvalArgs) -> Result<()> {
    if !(a.timeout > 0.0 && a.timeout.is_finite()) {
        anyhow::bail!("--timeout must be a positive number of seconds");
    }
    if a.episodes == 0 {
        anyhow::bail!("--episodes must be at least 1");
    }
    let mut policy = exported::ExportedPolicy::load(&a.policy, &a.which)?;
    let net =
        TransportConfig { mode: "client".into(), listen: vec![], connect: a.connect, zenoh_config: a.zenoh_config };
    let session = transport::open(&net).await?;
    let me = a.client.clone().unwrap_or_else(|| format!("valex-learner-{}", std::process::id()));
    let timeout = Duration::from_secs_f64(a.timeout);
    let mut env = remote_env::RemoteEnv::open(session, &a.run, &a.remote_env, &me, 1, timeout).await?;
    eprintln!(
        "valex: evaluating {} ({}) on {} served by {}",
        a.policy.display(),
        a.which,
        env.spec.env_id,
        env.spec.server
    );
    let bar = indicatif::ProgressBar::new(a.episodes as u64).with_style(
        indicatif::ProgressStyle::with_template("{bar:30} {pos}/{len} episodes {elapsed}").expect("static template"),
    );
    let report = evaluate::run(&mut policy, &mut env, a.episodes, a.seed, |done| bar.set_position(done as u64)).await;
    bar.finish_and_clear();
    let close = env.close().await;
    let report = report?;
    close?;
    println!("{}", serde_json::to_string(&report)?);
    Ok(())
}

impl TrainArgs {
    /// The typed flags as config keys, one row each: a flag given replaces its key after the
    /// `--set` overrides, so `--seed 2` and `--set run.seed=2` are one thing.
    fn overrides(&self) -> Result<Vec<(&'static str, toml::Value)>> {
        fn value<T: serde::Serialize + ?Sized>(
            key: &'static str,
            x: Option<&T>,
        ) -> Result<Option<(&'static str, toml::Value)>> {
            x.map(|x| Ok((key, toml::Value::try_from(x).with_context(|| format!("the value for {key}"))?))).transpose()
        }
        let list = |v: &Vec<String>| (!v.is_empty()).then_some(v.clone());
        let rows = [
            value("run.method", self.method.as_ref())?,
            value("run.seed", self.seed.as_ref())?,
            value("run.total_steps", self.total_steps.as_ref())?,
            value("run.name", self.name.as_ref())?,
            value("run.dir", self.run_dir.as_ref().or(self.resume.as_ref()))?,
            value("transport.listen", list(&self.listen).as_ref())?,
            value("transport.connect", list(&self.connect).as_ref())?,
            value("transport.mode", self.zenoh_mode.as_ref())?,
            value("transport.zenoh_config", self.zenoh_config.as_ref())?,
            value("actors.local", self.local_actors.as_ref())?,
            value("rollout.envs_per_actor", self.envs_per_actor.as_ref())?,
            value("env.backend", self.env_backend.as_ref())?,
            value("rollout.mode", self.rollout_mode.as_ref())?,
        ];
        Ok(rows.into_iter().flatten().collect())
    }
}

fn resolve(a: TrainArgs) -> Result<(Config, bool, bool)> {
    let path = match (&a.config, &a.resume) {
        (Some(c), _) => c.clone(),
        (None, Some(dir)) => dir.join("config.toml"),
        (None, None) => unreachable!("clap requires one"),
    };
    let mut cfg = Config::load_with(&path, &a.variant, &a.set, &a.overrides()?)?;
    if cfg.actors.local > 0 {
        cfg.rollout.actors = cfg.actors.local;
    }
    cfg.validate().with_context(|| format!("in config {}", path.display()))?;
    Ok((cfg, a.resume.is_some(), a.overwrite))
}

async fn train(args: TrainArgs) -> Result<()> {
    let print_config = args.print_config;
    let (cfg, resume, overwrite) = resolve(args)?;
    if print_config {
        print!("{}", toml::to_string_pretty(&cfg)?);
        return Ok(());
    }
    eprintln!(
        "valex: training {:?} on {} ({}) for {} steps (run {}, seed {}, {} actors x {} envs, {:?} mode), {}",
        cfg.run.method,
        cfg.env.id,
        cfg.env.backend.name(),
        cfg.run.total_steps,
        cfg.run.name,
        cfg.run.seed,
        cfg.rollout.actors,
        cfg.rollout.envs_per_actor,
        cfg.rollout.mode,
        if cfg.transport.mode == "client" {
            format!("zenoh client of {:?}", cfg.transport.connect)
        } else {
            format!("listening on {:?}", cfg.transport.listen)
        }
    );
    let summary = run::train(cfg, resume, overwrite).await?;
    println!(
        "trained {} steps in {} iterations, {:.0} s; run folder {}",
        summary.global_step,
        summary.iterations,
        summary.wall_s,
        summary.run_dir.display()
    );
    if let Some(ev) = summary.eval {
        println!(
            "final evaluation (πi v{}, {} episodes, deterministic): return {:.1} ± {:.1}{}",
            ev.policy_version,
            ev.summary.episodes,
            ev.summary.mean,
            ev.summary.std,
            ev.summary.success_rate.map(|s| format!(", success {:.0}%", 100.0 * s)).unwrap_or_default()
        );
    }
    Ok(())
}

fn secs(s: f64) -> Result<Duration> {
    Duration::try_from_secs_f64(s).with_context(|| format!("{s} is not a number of seconds"))
}

/// One malloc arena for the whole process, unless `MALLOC_ARENA_MAX` says otherwise. Ingest
/// decodes on zenoh's threads and frees on others; with glibc's per-thread arenas each arena
/// grows to hold the ingest queue's budget, so a flood's RSS scales with the thread count
/// (bench/results/ingest.json, `flood_glibc_default_arenas`). With one, it stays near the
/// budget, at no cost to the ingest rate; the numerics' hot paths do not allocate.
fn one_malloc_arena() {
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    if std::env::var_os("MALLOC_ARENA_MAX").is_none() {
        // SAFETY: mallopt only sets an allocator parameter; called before any other thread exists.
        unsafe {
            libc::mallopt(libc::M_ARENA_MAX, 1);
        }
    }
}

fn main() -> ExitCode {
    one_malloc_arena();
    let cli = Cli::parse();
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env().unwrap_or_else(|_| "info,zenoh=warn".into()),
        )
        .with_writer(std::io::stderr)
        .with_ansi(std::io::IsTerminal::is_terminal(&std::io::stderr()))
        .init();
    let runtime = match tokio::runtime::Runtime::new() {
        Ok(rt) => rt,
        Err(e) => {
            eprintln!("error: starting the async runtime: {e}");
            return ExitCode::FAILURE;
        }
    };
    let result = runtime.block_on(async {
        match cli.command {
            Cmd::Train(args) => train(args).await,
            Cmd::Eval(args) => eval(args).await,
            Cmd::Probe { net, run, timeout } => probe::run(&net.config(), &run, Duration::from_secs(timeout)).await,
            Cmd::Router { listen, connect, zenoh_config } => {
                router::run(&TransportConfig { mode: "router".into(), listen, connect, zenoh_config }).await
            }
            Cmd::Ingest { net, run, duration, stall } => {
                let args = sink::SinkArgs { duration: secs(duration)?, stall: secs(stall)? };
                sink::run(&net.config(), &run, args).await
            }
        }
    });
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) if e.is::<run::Interrupted>() => {
            eprintln!("interrupted: actors stopped, last checkpoint kept");
            ExitCode::from(130)
        }
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::FAILURE
        }
    }
}
