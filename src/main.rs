//! The `fxtrack` binary: a thin shell over [`fxtrack::cli`].

use std::io::IsTerminal;
use std::process::ExitCode;

use clap::Parser;

fn main() -> ExitCode {
    let cli = fxtrack::cli::Cli::parse();
    // A flight narrates its phases at info; offline commands only warn.
    let quiet = !matches!(cli.command, fxtrack::cli::Command::Fly(_));
    let level = match (cli.verbose, quiet) {
        (0, true) => "warn",
        (0, false) => "info",
        (1, _) => "debug",
        _ => "trace",
    };
    let filter = tracing_subscriber::EnvFilter::try_from_default_env()
        .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new(level));
    tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr)
        .with_ansi(std::io::stderr().is_terminal())
        .init();
    match fxtrack::cli::run(cli) {
        Ok(code) => code,
        Err(e) => {
            // The error and each of its causes, once.
            eprintln!("fxtrack: error: {}", fxtrack::Chain(&e));
            ExitCode::from(e.exit_code())
        }
    }
}
