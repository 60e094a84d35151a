//! The pipeline's iceoryx2 domain (pushq-messages' `Domain`) as the supervisor uses it:
//! readiness checks, dead-node cleanup before (re)starts, the final leftovers check, and
//! what `pushq-supervisor clean` and `list` do across the domains of the host.

use std::path::PathBuf;

use pushq_messages::Domain;
use pushq_messages::iceoryx2::node::NodeView;
use pushq_messages::iceoryx2::prelude::*;
use pushq_messages::iceoryx2::service::static_config::messaging_pattern::MessagingPattern as Pattern;
use tracing::{info, warn};

use crate::pipeline::DomainHooks;
use crate::status::SUPERVISOR_NODE;

impl DomainHooks for Domain {
    fn service_opened_by(&self, service: &str, group: u32) -> Result<bool, String> {
        let name = ServiceName::new(service)
            .map_err(|_| format!("service name {service:?} is invalid"))?;
        let mut opened = false;
        ipc::Service::list(self.config(), |details| {
            let pubsub = matches!(
                details.static_details.messaging_pattern(),
                Pattern::PublishSubscribe(_)
            );
            if pubsub && details.static_details.name() == &name {
                opened = details.dynamic_details.is_some_and(|d| {
                    d.nodes.iter().any(|node| match node {
                        NodeState::Alive(view) => view
                            .details()
                            .as_ref()
                            .is_some_and(|n| in_group(n.process_id().value(), group)),
                        _ => false,
                    })
                });
                return CallbackProgression::Stop;
            }
            CallbackProgression::Continue
        })
        .map_err(|e| format!("domain {}: cannot list services: {e:?}", self.name()))?;
        Ok(opened)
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

    fn cleanup_in_background(&self) -> Option<std::thread::JoinHandle<()>> {
        let domain = self.clone();
        std::thread::Builder::new()
            .name("dead-node-cleanup".into())
            .spawn(move || DomainHooks::cleanup_dead_nodes(&domain))
            .ok()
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
    /// running, recognised by their supervisor's dead status node of that pid: what a
    /// supervisor does at start.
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
        // A name of that shape proves nothing (a test's `e2e-motor-<pid>-<n>` has it): only
        // a domain whose dead supervisor node has the pid of its name was a supervisor's.
        if scope == Stale::DeadSupervisors && !has_dead_supervisor_node(&domain, &name) {
            continue;
        }
        // Counted before and after: the purge's own count misses what its dead-node
        // cleanup (iceoryx2's) removed first, most of a domain's files.
        let before = domain_files(&domain);
        match domain.purge_if_idle() {
            Ok(0) => {}
            Ok(_) => removed.push(Removed {
                domain: name,
                files: before.saturating_sub(domain_files(&domain)),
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

/// Whether `domain` holds a dead `pushq-supervisor` node of the pid its `name` ends with.
fn has_dead_supervisor_node(domain: &Domain, name: &str) -> bool {
    let Some(pid) = name
        .rsplit_once('-')
        .and_then(|(_, p)| p.parse::<i32>().ok())
    else {
        return false;
    };
    let mut found = false;
    let _ = Node::<ipc::Service>::list(domain.config(), |state| {
        if let NodeState::Dead(view) = &state
            && view.details().as_ref().is_some_and(|d| {
                d.name().as_str() == SUPERVISOR_NODE && d.process_id().value() == pid
            })
        {
            found = true;
            return CallbackProgression::Stop;
        }
        CallbackProgression::Continue
    });
    found
}

/// Every file `domain` has on the host, its marker included.
fn domain_files(domain: &Domain) -> usize {
    domain.leftovers().len() + usize::from(domain.marker().is_some())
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

/// Whether process `pid` is in process group `group` (each child leads its own group, so
/// this also covers a program that is a script starting the real process).
fn in_group(pid: i32, group: u32) -> bool {
    if pid as u32 == group {
        return true;
    }
    // SAFETY: plain syscall on a pid; -1 (gone, or not ours to ask) is simply no match.
    let pgid = unsafe { libc::getpgid(pid) };
    pgid >= 0 && pgid as u32 == group
}

/// A process (iceoryx2 node) of a domain, as [`list_domains`] found it.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct NodeEntry {
    /// The node name (`pushq-sim`, `pushq-tracker`, …; empty if it has none).
    pub name: String,
    pub pid: i32,
    /// Dead: its process is gone and left its files (`pushq-supervisor clean` removes them).
    pub alive: bool,
}

/// A service of a domain: its name, pattern and how many nodes have it open.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct ServiceEntry {
    pub name: String,
    /// `publish-subscribe` or `event`, as iceoryx2 prints it.
    pub pattern: String,
    pub nodes: usize,
}

/// One domain on the host with its nodes and services.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct DomainEntry {
    pub name: String,
    pub nodes: Vec<NodeEntry>,
    pub services: Vec<ServiceEntry>,
    /// Files besides iceoryx2's marker: none once a pipeline stopped cleanly.
    pub files: usize,
}

impl DomainEntry {
    pub fn alive(&self) -> usize {
        self.nodes.iter().filter(|n| n.alive).count()
    }

    /// No live process, and files of dead ones (or half-made services) left behind.
    pub fn is_stale(&self) -> bool {
        self.alive() == 0 && self.files > 0
    }
}

impl std::fmt::Display for DomainEntry {
    /// `domain NAME: N live process(es), M dead`, then one indented line per node and service.
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let dead = self.nodes.len() - self.alive();
        if self.alive() == 0 && self.files == 0 {
            // A fixed-name domain after a clean stop: iceoryx2's 16-byte marker, kept for
            // the domain's next run.
            return write!(
                f,
                "domain {}: stopped cleanly (only iceoryx2's marker is kept, for its next run)",
                self.name
            );
        }
        write!(f, "domain {}: {} live process(es)", self.name, self.alive())?;
        if dead > 0 {
            write!(f, ", {dead} dead")?;
        }
        if self.is_stale() {
            write!(f, " (stale: `pushq-supervisor clean` removes it)")?;
        }
        for n in &self.nodes {
            let name = if n.name.is_empty() {
                "(unnamed)"
            } else {
                &n.name
            };
            let state = if n.alive { "" } else { ", dead" };
            write!(f, "\n  process {name} (pid {}{state})", n.pid)?;
        }
        for s in &self.services {
            write!(
                f,
                "\n  service {} ({}, {} node(s))",
                s.name, s.pattern, s.nodes
            )?;
        }
        Ok(())
    }
}

/// Every pushq domain on this host ([`pushq_messages::domains_on_host`]) with its nodes
/// (alive or dead) and services, sorted by name. Only reads: nothing is created or removed.
pub fn list_domains() -> Vec<DomainEntry> {
    let mut entries = Vec::new();
    for name in pushq_messages::domains_on_host() {
        let Ok(domain) = Domain::from_name(&name) else {
            continue;
        };
        let mut nodes = Vec::new();
        let _ = Node::<ipc::Service>::list(domain.config(), |state| {
            let (view_details, alive) = match &state {
                NodeState::Alive(view) => (view.details().clone(), true),
                NodeState::Dead(view) => (view.details().clone(), false),
                _ => (None, false),
            };
            if let Some(d) = view_details {
                nodes.push(NodeEntry {
                    name: d.name().to_string(),
                    pid: d.process_id().value(),
                    alive,
                });
            }
            CallbackProgression::Continue
        });
        nodes.sort_by(|a, b| (&a.name, a.pid).cmp(&(&b.name, b.pid)));
        let mut services = Vec::new();
        let _ = ipc::Service::list(domain.config(), |details| {
            services.push(ServiceEntry {
                name: details.static_details.name().to_string(),
                pattern: match details.static_details.messaging_pattern() {
                    Pattern::PublishSubscribe(_) => "publish-subscribe".into(),
                    Pattern::Event(_) => "event".into(),
                    other => other.to_string(),
                },
                nodes: details.dynamic_details.map_or(0, |d| d.nodes.len()),
            });
            CallbackProgression::Continue
        });
        services.sort_by(|a, b| (&a.name, &a.pattern).cmp(&(&b.name, &b.pattern)));
        entries.push(DomainEntry {
            files: domain.leftovers().len(),
            name,
            nodes,
            services,
        });
    }
    entries
}
