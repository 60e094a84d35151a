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

/// A domain that [`clean_stale_domains`] removed, with the number of its files.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Removed {
    pub domain: String,
    pub files: usize,
}

/// Which domains [`clean_stale_domains`] may remove.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Stale {
    /// Only `auto` domains (`<launch file stem>-<pid>`) of supervisors that are no longer
    /// running: what a supervisor does at start.
    DeadSupervisors,
    /// Every domain without a live node (`pushq-supervisor clean`), except one whose
    /// supervisor still runs or whose files changed in the last [`SETTLE`] (a pipeline
    /// starting or stopping right now).
    Idle,
}

/// How long a domain's files must have been left alone before `clean` takes it for dead.
pub const SETTLE: std::time::Duration = std::time::Duration::from_secs(2);

/// Removes every file of the domains on this host that no live process uses: no node of
/// theirs is alive, and (for [`Stale::DeadSupervisors`]) the supervisor whose pid is in the
/// name is gone. A domain with a live node is never touched; nor is `except` (this run's).
/// What `SIGKILL` of a supervisor leaves (its children die with it, their nodes are dead)
/// is thus gone at the next start.
pub fn clean_stale_domains(scope: Stale, except: &str) -> Vec<Removed> {
    let mut removed = Vec::new();
    for name in pushq_messages::domains_on_host() {
        if name == except {
            continue;
        }
        let gone = supervisor_gone(&name);
        if gone == Some(false) || (scope == Stale::DeadSupervisors && gone.is_none()) {
            continue;
        }
        let Ok(domain) = Domain::from_name(&name) else {
            continue;
        };
        if scope == Stale::Idle && touched_within(&domain, SETTLE) {
            continue;
        }
        match domain.purge_if_idle() {
            Ok(0) => {}
            Ok(files) => removed.push(Removed {
                domain: name,
                files,
            }),
            Err(e) => warn!("{e}"),
        }
    }
    removed
}

/// For an `auto`-shaped name (`…-<pid>`): whether its supervisor no longer runs (the pid
/// is gone, or now belongs to a process that is no pushq-supervisor). `None` for other
/// names.
fn supervisor_gone(name: &str) -> Option<bool> {
    let pid = name.rsplit_once('-')?.1.parse::<u32>().ok()?;
    Some(match std::fs::read_to_string(format!("/proc/{pid}/comm")) {
        // The kernel keeps 15 characters of the name.
        Ok(comm) => comm.trim().is_empty() || !"pushq-supervisor".starts_with(comm.trim()),
        Err(_) => true,
    })
}

/// Whether any file of `domain` changed within `age`.
fn touched_within(domain: &Domain, age: std::time::Duration) -> bool {
    domain
        .leftovers()
        .into_iter()
        .chain(domain.marker())
        .filter_map(|p| std::fs::metadata(p).and_then(|m| m.modified()).ok())
        .any(|t| t.elapsed().map_or(true, |e| e < age))
}
