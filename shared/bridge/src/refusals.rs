//! Why a link did not come up, from Zenoh's own log events: Zenoh hands the bridge no error
//! for a refused TLS handshake or a failed dial (it retries by itself), so this tracing
//! layer keeps the reasons for the bridge's link watch to say in one line of its own.

use std::fmt::Write as _;
use std::io::IsTerminal;
use std::sync::{Arc, Mutex};

use pushq_messages::iceoryx2::prelude::{LogLevel, set_log_level_from_env_or};
use tracing::field::{Field, Visit};
use tracing::{Event, Level, Subscriber};
use tracing_subscriber::filter::{FilterExt, Targets};
use tracing_subscriber::layer::{Context, Filter, SubscriberExt};
use tracing_subscriber::util::SubscriberInitExt;
use tracing_subscriber::{EnvFilter, Layer};

/// Zenoh's dialler: logs each failed attempt at debug level only.
const DIALLER: &str = "zenoh::net::runtime::orchestrator";
/// Zenoh's TLS listener: logs a refused handshake as a warning with a misleading hint.
const TLS_LISTENER: &str = "zenoh_link_tls::unicast";
/// The hint Zenoh's TLS listener appends to every accept error, a refused handshake included.
const HINT: &str = ". Hint: increase the system open file limit.";

/// What was seen since the link watch last looked.
#[derive(Debug, Default)]
struct Seen {
    /// The newest failed dial: `(endpoint, reason)`.
    dial: Option<(String, String)>,
    /// Handshakes the TLS listener refused, oldest first.
    refused: Vec<String>,
    /// Other warnings of the TLS listener (kept out of the main log with its hint).
    warnings: Vec<String>,
}

/// The reasons collected; cloned into the layer and the link watch.
#[derive(Clone, Debug, Default)]
pub struct Refusals(Arc<Mutex<Seen>>);

impl Refusals {
    /// The newest failed dial to `endpoint` (`tls/10.77.0.1:7447`), if any.
    pub fn last_dial_failure(&self, endpoint: &str) -> Option<String> {
        let seen = self.0.lock().ok()?;
        match &seen.dial {
            Some((e, reason)) if e == endpoint => Some(reason.clone()),
            _ => None,
        }
    }

    /// Refused handshakes and other TLS listener warnings since the last call.
    pub fn take(&self) -> (Vec<String>, Vec<String>) {
        match self.0.lock() {
            Ok(mut seen) => (
                std::mem::take(&mut seen.refused),
                std::mem::take(&mut seen.warnings),
            ),
            Err(_) => (Vec::new(), Vec::new()),
        }
    }

    /// The layer that fills this in, with the only events it looks at.
    pub fn layer<S>(&self) -> impl Layer<S>
    where
        S: Subscriber + for<'a> tracing_subscriber::registry::LookupSpan<'a>,
    {
        RefusalLayer(self.clone()).with_filter(Self::targets())
    }

    fn targets() -> Targets {
        Targets::new()
            .with_target(DIALLER, Level::DEBUG)
            .with_target(TLS_LISTENER, Level::WARN)
    }

    /// The filter the process's log lines need: Zenoh's TLS listener warnings are said by
    /// the bridge instead (its hint about open files is wrong for a refused peer).
    pub fn quiet_tls_listener<S: Subscriber>() -> impl Filter<S> {
        Targets::new()
            .with_default(Level::TRACE)
            .with_target(TLS_LISTENER, Level::ERROR)
    }

    fn record(&self, target: &str, message: String) {
        let Ok(mut seen) = self.0.lock() else {
            return;
        };
        if target.starts_with(TLS_LISTENER) {
            match message.strip_suffix(HINT) {
                Some(reason) => seen.refused.push(reason.to_string()),
                None => seen.warnings.push(message),
            }
            // A flood of refusals is counted by the watch, not kept without bound.
            seen.refused.truncate(64);
            seen.warnings.truncate(64);
        } else if let Some(rest) = message.strip_prefix("Unable to connect to configured peer ")
            && let Some((endpoint, reason)) = rest.split_once("! ")
        {
            // Zenoh shows the endpoint with its TLS settings (`tls/IP:port#root_ca…`).
            let endpoint = endpoint.split('#').next().unwrap_or(endpoint);
            let reason = reason.rsplit_once(". Retry in").map_or(reason, |(r, _)| r);
            // Zenoh's errors end with the source line they were made at.
            let reason = match reason.rsplit_once(" at ") {
                Some((r, at)) if at.contains(".rs:") => r,
                _ => reason,
            };
            seen.dial = Some((endpoint.to_string(), reason.trim().to_string()));
        }
    }
}

/// pushq's logging convention (`pushq_process::init_logging`: stderr, `RUST_LOG`, default
/// info, iceoryx2 fatal only) with the refusal layer beside it; returns what it collects.
pub fn init_logging() -> Refusals {
    let filter = EnvFilter::try_from_default_env().unwrap_or_else(|_| EnvFilter::new("info"));
    set_log_level_from_env_or(LogLevel::Fatal);
    let refusals = Refusals::default();
    let lines = tracing_subscriber::fmt::layer()
        .with_ansi(std::io::stderr().is_terminal())
        .with_writer(std::io::stderr)
        .with_filter(filter.and(Refusals::quiet_tls_listener()));
    tracing_subscriber::registry()
        .with(lines)
        .with(refusals.layer())
        .init();
    refusals
}

struct RefusalLayer(Refusals);

impl<S: Subscriber> Layer<S> for RefusalLayer {
    fn on_event(&self, event: &Event<'_>, _ctx: Context<'_, S>) {
        let mut message = Message(String::new());
        event.record(&mut message);
        self.0.record(event.metadata().target(), message.0);
    }
}

struct Message(String);

impl Visit for Message {
    fn record_debug(&mut self, field: &Field, value: &dyn std::fmt::Debug) {
        if field.name() == "message" {
            let _ = write!(self.0, "{value:?}");
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn reasons_are_taken_from_zenohs_lines() {
        let r = Refusals::default();
        r.record(
            DIALLER,
            "Unable to connect to configured peer tls/10.77.0.1:7447#enable_mtls=true! Can not create a new \
             TLS link bound to IpAddress(V4(10.77.0.1)): invalid peer certificate: \
             UnknownIssuer at /src/zenoh-link-tls-1.10.2/src/unicast.rs:226.. Retry in 100ms."
                .into(),
        );
        assert_eq!(
            r.last_dial_failure("tls/10.77.0.1:7447").as_deref(),
            Some(
                "Can not create a new TLS link bound to IpAddress(V4(10.77.0.1)): invalid \
                 peer certificate: UnknownIssuer"
            )
        );
        assert_eq!(r.last_dial_failure("tls/10.77.0.2:7447"), None);
        r.record(TLS_LISTENER, format!("peer sent no certificates{HINT}"));
        r.record(
            TLS_LISTENER,
            "Error getting client cert common name: x".into(),
        );
        assert_eq!(
            r.take(),
            (
                vec!["peer sent no certificates".to_string()],
                vec!["Error getting client cert common name: x".to_string()]
            )
        );
        assert_eq!(r.take(), (vec![], vec![]));
    }
}
