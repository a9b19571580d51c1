//! The `pipeline` command line (see `pipeline::cli`).

use clap::Parser;
use std::process::ExitCode;

/// Exit codes: 0 all done, 1 some patients failed, 2 bad usage or manifest.
fn main() -> ExitCode {
    tracing_subscriber::fmt()
        .with_env_filter(tracing_subscriber::EnvFilter::from_default_env())
        .with_writer(std::io::stderr)
        .init();
    let cli = pipeline::cli::Cli::parse();
    match pipeline::cli::dispatch(cli.command) {
        Ok(code) => code,
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::from(2)
        }
    }
}
