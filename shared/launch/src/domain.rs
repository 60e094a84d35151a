//! The pipeline's iceoryx2 domain (pushq-messages' `Domain`) as the supervisor uses it:
//! readiness checks, dead-node cleanup before (re)starts, and the final leftovers check.

use std::path::PathBuf;

use pushq_messages::Domain;
use tracing::{info, warn};

use crate::pipeline::DomainHooks;

impl DomainHooks for Domain {
    fn service_exists(&self, service: &str) -> Result<bool, String> {
        Domain::service_exists(self, service).map_err(|e| e.to_string())
    }

    fn cleanup_dead_nodes(&self) {
        match Domain::cleanup_dead_nodes(self) {
            Ok(0) => {}
            Ok(n) => info!(
                "removed what {n} dead node(s) left in domain {}",
                self.name()
            ),
            Err(e) => warn!("{e}"),
        }
    }
}

/// After every process of the domain is gone: cleans up dead nodes and returns what is
/// still left in `/dev/shm` and iceoryx2's folders (iceoryx2's per-domain marker aside).
/// With `remove_marker` (a domain unique to this run) the marker is removed too once
/// nothing else is left, so that per-run domains do not pile up.
pub fn finish_domain(domain: &Domain, remove_marker: bool) -> Vec<PathBuf> {
    DomainHooks::cleanup_dead_nodes(domain);
    let leftovers = domain.leftovers();
    if leftovers.is_empty()
        && remove_marker
        && let Err(e) = domain.remove_marker()
    {
        warn!("{e}");
    }
    leftovers
}
