//! Whether a domain has a running pipeline: `pushq-view`, `pushq-record` and
//! `pushq-profile` wait a little for one and otherwise refuse the domain with one line,
//! since a typo'd `--domain` would open empty services and write empty files, forever.

use std::time::{Duration, Instant};

use crate::domain::{Domain, domains_on_host};

/// How often the wait looks at the domain's nodes.
const POLL: Duration = Duration::from_millis(100);

/// No live process in the domain (besides the caller's own) within the wait.
#[derive(Clone, Debug, thiserror::Error, PartialEq)]
#[error(
    "domain {domain}: no running pipeline (no other live process after {waited_s} s); running domains: {} (check --domain)",
    if running.is_empty() { "none".to_string() } else { running.join(", ") }
)]
pub struct NoPipeline {
    pub domain: String,
    pub waited_s: f64,
    /// The other domains on this host with a live process, sorted.
    pub running: Vec<String>,
}

/// Waits up to `wait` (checking every 100 ms) until `domain` has more than `own` live
/// nodes, `own` being the caller's nodes already open in it (0 when called before
/// creating any), so a tool started together with its pipeline is not refused.
pub fn wait_for_pipeline(domain: &Domain, wait: Duration, own: usize) -> Result<(), NoPipeline> {
    let start = Instant::now();
    loop {
        if live_nodes(domain) > own {
            return Ok(());
        }
        if start.elapsed() >= wait {
            break;
        }
        std::thread::sleep(POLL);
    }
    Err(NoPipeline {
        domain: domain.name().to_string(),
        waited_s: wait.as_secs_f64(),
        running: running_domains()
            .into_iter()
            .filter(|n| n != domain.name())
            .collect(),
    })
}

/// The domains on this host with at least one live node, sorted.
pub fn running_domains() -> Vec<String> {
    domains_on_host()
        .into_iter()
        .filter(|name| Domain::from_name(name).is_ok_and(|d| live_nodes(&d) > 0))
        .collect()
}

/// Live nodes of `domain`; 0 when it has no file on this host (so that looking at a
/// typo'd domain does not depend on what iceoryx2 makes of a missing node directory).
fn live_nodes(domain: &Domain) -> usize {
    if !domains_on_host().iter().any(|d| d == domain.name()) {
        return 0;
    }
    domain.node_counts().map_or(0, |c| c.alive)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_refusal_is_one_line_naming_the_running_domains() {
        let e = NoPipeline {
            domain: "typo".into(),
            waited_s: 5.0,
            running: vec![],
        };
        assert_eq!(
            e.to_string(),
            "domain typo: no running pipeline (no other live process after 5 s); running domains: none (check --domain)"
        );
        let e = NoPipeline {
            running: vec!["sim-1".into(), "sim-2".into()],
            ..e
        };
        assert!(
            e.to_string()
                .contains("running domains: sim-1, sim-2 (check")
        );
    }

    #[test]
    fn a_domain_without_nodes_is_refused_after_the_wait() {
        let d = Domain::from_name(&format!("nopipe-{}", std::process::id())).unwrap();
        let start = Instant::now();
        let e = wait_for_pipeline(&d, Duration::from_millis(300), 0).unwrap_err();
        assert!(start.elapsed() >= Duration::from_millis(300));
        assert_eq!(e.domain, d.name());
        assert!(!e.running.contains(&d.name().to_string()));
    }
}
