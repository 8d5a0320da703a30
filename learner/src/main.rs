//! `valex-learner`: the command line. Everything it runs lives in the library.

use clap::{Parser, Subcommand};

#[derive(Parser)]
#[command(name = "valex-learner", version, about = "valex learner: trains exploitation and exploration policies from actors over Zenoh")]
struct Cli {
    #[command(subcommand)]
    command: Cmd,
}

#[derive(Subcommand)]
enum Cmd {}

fn main() {
    let _ = Cli::parse();
}
