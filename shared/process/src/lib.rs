//! What every pushq process binary does first: one logging convention for the whole
//! tree (`tracing` to stderr, `RUST_LOG`, default `info`; error = failure, warn =
//! degraded, info = lifecycle, debug = per frame) and a one-line error with exit 1.

use pushq_messages::iceoryx2::prelude::{LogLevel, set_log_level_from_env_or};
use std::io::IsTerminal;
use std::process::ExitCode;
use tracing_subscriber::EnvFilter;

/// Sets up logging. iceoryx2's own console logger only speaks on fatal errors
/// (`IOX2_LOG_LEVEL` overrides): the process's own error line says what went wrong once.
pub fn init_logging() {
    let filter = EnvFilter::try_from_default_env().unwrap_or_else(|_| EnvFilter::new("info"));
    set_log_level_from_env_or(LogLevel::Fatal);
    tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_ansi(std::io::stderr().is_terminal())
        .with_writer(std::io::stderr)
        .init();
}

/// Runs a process body after [`init_logging`]; a failure prints `NAME: error: …` as one
/// line (the causes joined by `: `) and exits 1.
pub fn run(name: &str, body: impl FnOnce() -> anyhow::Result<()>) -> ExitCode {
    init_logging();
    match body() {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            let line = format!("{e:#}").replace('\n', " ");
            eprintln!("{name}: error: {line}");
            ExitCode::FAILURE
        }
    }
}
