//! The refusal of a domain with no pipeline: a typo'd `--domain` would otherwise open
//! empty services and log nothing, forever.

use std::time::{Duration, Instant};

use pushq_messages::{Domain, domains_on_host};

/// No live iceoryx2 node in the domain within the wait.
#[derive(Debug, thiserror::Error, PartialEq)]
#[error(
    "domain {domain}: no running pipeline (no live process after {waited_s} s); running domains: {running}"
)]
pub struct NoPipeline {
    pub domain: String,
    pub waited_s: f64,
    /// Comma-separated names, or "none".
    pub running: String,
}

/// Waits up to `wait` for a process of `domain` to be alive (checked every 100 ms), so a
/// viewer started together with its pipeline is not refused. Call it before creating
/// the caller's own node, which would count as alive.
pub fn wait_for_pipeline(domain: &Domain, wait: Duration) -> Result<(), NoPipeline> {
    let start = Instant::now();
    loop {
        if is_running(domain) {
            return Ok(());
        }
        if start.elapsed() >= wait {
            break;
        }
        std::thread::sleep(Duration::from_millis(100));
    }
    let running: Vec<String> = domains_on_host()
        .into_iter()
        .filter(|name| Domain::from_name(name).is_ok_and(|d| is_running(&d)))
        .collect();
    Err(NoPipeline {
        domain: domain.name().to_string(),
        waited_s: wait.as_secs_f64(),
        running: if running.is_empty() {
            "none".to_string()
        } else {
            running.join(", ")
        },
    })
}

fn is_running(domain: &Domain) -> bool {
    domains_on_host().iter().any(|d| d == domain.name())
        && domain.node_counts().is_ok_and(|c| c.alive > 0)
}
