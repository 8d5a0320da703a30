//! `valex-learner`: the command line. Everything it runs lives in the library.

use std::time::Duration;

use clap::{Args, Parser, Subcommand};
use valex_learner::{probe, transport::TransportConfig};

#[derive(Parser)]
#[command(name = "valex-learner", version, about = "valex learner: trains exploitation and exploration policies from actors over Zenoh")]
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
    zenoh_config: Option<std::path::PathBuf>,
}

impl Net {
    fn config(self) -> TransportConfig {
        TransportConfig { mode: self.mode, listen: self.listen, connect: self.connect, zenoh_config: self.zenoh_config }
    }
}

#[derive(Subcommand)]
enum Cmd {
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
}

fn main() -> std::process::ExitCode {
    let cli = Cli::parse();
    tracing_subscriber::fmt()
        .with_env_filter(tracing_subscriber::EnvFilter::try_from_default_env().unwrap_or_else(|_| "warn".into()))
        .with_writer(std::io::stderr)
        .init();
    let runtime = match tokio::runtime::Runtime::new() {
        Ok(rt) => rt,
        Err(e) => {
            eprintln!("error: starting the async runtime: {e}");
            return std::process::ExitCode::FAILURE;
        }
    };
    let result = runtime.block_on(async {
        match cli.command {
            Cmd::Probe { net, run, timeout } => probe::run(&net.config(), &run, Duration::from_secs(timeout)).await,
        }
    });
    match result {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            std::process::ExitCode::FAILURE
        }
    }
}
