//! What every pushq process binary does first: one logging convention for the whole
//! tree (`tracing` to stderr, `RUST_LOG`, default `info`; error = failure, warn =
//! degraded, info = lifecycle, debug = per frame), a one-line error with exit 1, and
//! numeric flag values checked by name before use (`values`).

pub mod values;

use pushq_messages::iceoryx2::prelude::{LogLevel, set_log_level_from_env_or};
use std::io::IsTerminal;
use std::process::ExitCode;
use std::time::{Duration, Instant};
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

/// A warning that can repeat once per frame (a stalled peer, a full queue) is logged at
/// most once per `every`, with the count of the occurrences held back since: a fault
/// must not flood the log and bury what came before it.
#[derive(Debug)]
pub struct Throttle {
    every: Duration,
    last: Option<Instant>,
    held: u64,
}

impl Throttle {
    /// The interval for repeated warnings across pushq: one line per kind per 10 s.
    pub const EVERY: Duration = Duration::from_secs(10);

    pub fn new(every: Duration) -> Throttle {
        Throttle {
            every,
            last: None,
            held: 0,
        }
    }

    /// One occurrence now: `Some(held)` when it is to be logged (`held` occurrences were
    /// not logged since the last line), `None` when it is held back.
    pub fn ready(&mut self) -> Option<u64> {
        self.ready_at(Instant::now())
    }

    fn ready_at(&mut self, now: Instant) -> Option<u64> {
        match self.last {
            Some(last) if now.duration_since(last) < self.every => {
                self.held += 1;
                None
            }
            _ => {
                self.last = Some(now);
                Some(std::mem::take(&mut self.held))
            }
        }
    }
}

impl Default for Throttle {
    fn default() -> Throttle {
        Throttle::new(Throttle::EVERY)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn one_line_per_interval_with_the_count_held_back() {
        let mut t = Throttle::new(Duration::from_secs(10));
        let t0 = Instant::now();
        assert_eq!(t.ready_at(t0), Some(0));
        for ms in 1..=500 {
            assert_eq!(t.ready_at(t0 + Duration::from_millis(ms * 10)), None);
        }
        assert_eq!(t.ready_at(t0 + Duration::from_secs(10)), Some(500));
        assert_eq!(t.ready_at(t0 + Duration::from_secs(11)), None);
        assert_eq!(t.ready_at(t0 + Duration::from_secs(30)), Some(1));
    }
}
