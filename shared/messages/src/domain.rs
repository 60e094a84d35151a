//! One iceoryx2 domain per pipeline instance: a name mapped to a unique file prefix,
//! so parallel pipelines and tests on one host never see each other's services.

use std::path::{Path, PathBuf};

use iceoryx2::config::Config;
use iceoryx2::node::{NodeView, NodeWaitFailure};
use iceoryx2::prelude::*;

/// Environment variable naming the domain of every pushq process.
pub const DOMAIN_ENV: &str = "PUSHQ_DOMAIN";
/// Longest domain name accepted.
pub const MAX_DOMAIN_LEN: usize = 32;
/// Where iceoryx2 keeps shared memory segments on Linux.
const SHM_DIR: &str = "/dev/shm";

/// Longest wait for another process to finish cleaning a dead node.
pub const CLEANUP_WAIT: core::time::Duration = core::time::Duration::from_secs(1);

/// A bad domain name or an iceoryx2 failure while setting up a domain.
#[derive(Debug, thiserror::Error, PartialEq, Eq)]
pub enum DomainError {
    #[error("domain name {0:?}: expected 1 to {MAX_DOMAIN_LEN} characters of A-Z a-z 0-9 _ -")]
    InvalidName(String),
    #[error("node name {0:?}: not a valid iceoryx2 node name")]
    InvalidNodeName(String),
    #[error("domain {domain}: cannot create node {node:?}: {detail}")]
    NodeCreation {
        domain: String,
        node: String,
        detail: String,
    },
    #[error("domain {domain}: cannot list nodes: {detail}")]
    NodeList { domain: String, detail: String },
    #[error("domain {domain}: service name {name:?} is invalid")]
    InvalidServiceName { domain: String, name: String },
}

/// A named iceoryx2 domain. All pushq processes of one pipeline use the same name.
#[derive(Clone, Debug)]
pub struct Domain {
    name: String,
    config: Config,
}

impl Domain {
    /// The domain `name`, whose files are prefixed `pushq.<name>.`. The dots cannot
    /// occur in a name, so no domain's prefix is a prefix of another's.
    pub fn from_name(name: &str) -> Result<Domain, DomainError> {
        let valid = !name.is_empty()
            && name.len() <= MAX_DOMAIN_LEN
            && name
                .bytes()
                .all(|b| b.is_ascii_alphanumeric() || b == b'_' || b == b'-');
        if !valid {
            return Err(DomainError::InvalidName(name.to_string()));
        }
        // Defaults, not `Config::global_config()`: every pushq process must build the
        // same config whatever iceoryx2 config files a user has lying around.
        let mut config = Config::default();
        let prefix = format!("pushq.{name}.");
        config.global.prefix = FileName::new(prefix.as_bytes())
            .map_err(|_| DomainError::InvalidName(name.to_string()))?;
        Ok(Domain {
            name: name.to_string(),
            config,
        })
    }

    /// The domain named by `$PUSHQ_DOMAIN`, or `default` when it is unset or empty.
    pub fn from_env_or(default: &str) -> Result<Domain, DomainError> {
        match std::env::var(DOMAIN_ENV) {
            Ok(v) if !v.is_empty() => Domain::from_name(&v),
            _ => Domain::from_name(default),
        }
    }

    pub fn name(&self) -> &str {
        &self.name
    }

    /// The file prefix of this domain (`pushq.<name>.`).
    pub fn prefix(&self) -> String {
        format!("pushq.{}.", self.name)
    }

    /// The iceoryx2 configuration of this domain (pass it to `NodeBuilder::config`).
    pub fn config(&self) -> &Config {
        &self.config
    }

    /// A node of this domain, named after the process (`iox2 node list` shows it).
    /// Creating a node also reaps the dead nodes of the domain (iceoryx2 default).
    pub fn node(&self, name: &str) -> Result<Node<ipc::Service>, DomainError> {
        let node_name =
            NodeName::new(name).map_err(|_| DomainError::InvalidNodeName(name.to_string()))?;
        let node = NodeBuilder::new()
            .config(&self.config)
            .name(&node_name)
            // pushq processes handle SIGINT/SIGTERM through the WaitSet / Node::wait.
            .signal_handling_mode(SignalHandlingMode::HandleTerminationRequests)
            .create::<ipc::Service>()
            .map_err(|e| DomainError::NodeCreation {
                domain: self.name.clone(),
                node: name.to_string(),
                detail: format!("{e:?}"),
            })?;
        restore_job_control(&node);
        Ok(node)
    }

    /// Removes the resources of every dead node of this domain (a process killed
    /// without dropping its ports). Returns how many dead nodes were removed.
    ///
    /// When another process is already cleaning a dead node (every new iceoryx2 node
    /// reaps dead ones), this waits up to [`CLEANUP_WAIT`] for it to finish: only then
    /// is the dead node's publisher slot free for its replacement.
    pub fn cleanup_dead_nodes(&self) -> Result<usize, DomainError> {
        let mut dead = Vec::new();
        Node::<ipc::Service>::list(&self.config, |state| {
            if let NodeState::Dead(view) = state {
                dead.push(view);
            }
            CallbackProgression::Continue
        })
        .map_err(|e| DomainError::NodeList {
            domain: self.name.clone(),
            detail: format!("{e:?}"),
        })?;
        let mut removed = 0;
        for view in dead {
            let id = *view.id();
            match view.blocking_remove_stale_resources(CLEANUP_WAIT) {
                Ok(()) => removed += 1,
                Err(e) => tracing::warn!(
                    domain = %self.name,
                    node = ?id,
                    "cannot remove stale resources of dead node: {e:?}"
                ),
            }
        }
        Ok(removed)
    }

    /// Counts of the alive and dead nodes of this domain.
    pub fn node_counts(&self) -> Result<NodeCounts, DomainError> {
        let mut counts = NodeCounts::default();
        Node::<ipc::Service>::list(&self.config, |state| {
            match state {
                NodeState::Alive(_) => counts.alive += 1,
                NodeState::Dead(_) => counts.dead += 1,
                NodeState::Inaccessible(_) | NodeState::Undefined(_) => counts.other += 1,
            }
            CallbackProgression::Continue
        })
        .map_err(|e| DomainError::NodeList {
            domain: self.name.clone(),
            detail: format!("{e:?}"),
        })?;
        Ok(counts)
    }

    /// Whether the publish-subscribe service `service_name` (e.g. `pushq/frames`)
    /// exists in this domain: the supervisor's readiness check.
    pub fn service_exists(&self, service_name: &str) -> Result<bool, DomainError> {
        let name: ServiceName =
            service_name
                .try_into()
                .map_err(|_| DomainError::InvalidServiceName {
                    domain: self.name.clone(),
                    name: service_name.to_string(),
                })?;
        // An error here means half-written service files, i.e. not ready yet.
        Ok(
            ipc::Service::does_exist(&name, &self.config, MessagingPattern::PublishSubscribe)
                .unwrap_or(false),
        )
    }

    /// Every file this domain has on the host: shared memory in `/dev/shm` and the
    /// service/node files under iceoryx2's root (`/tmp/iceoryx2`), except the domain
    /// marker (see [`Domain::marker`]). Empty once all processes of the domain have
    /// exited cleanly (or were cleaned up).
    pub fn leftovers(&self) -> Vec<PathBuf> {
        let prefix = self.prefix();
        let root = PathBuf::from(self.config.global.root_path().to_string());
        let mut found = Vec::new();
        collect_prefixed(Path::new(SHM_DIR), &prefix, false, &mut found);
        collect_prefixed(&root, &prefix, true, &mut found);
        found.retain(|p| !is_marker(p));
        found.sort();
        found
    }

    /// iceoryx2's 16-byte "global management segment" of this domain
    /// (`/dev/shm/<prefix><hash>_node.<version>.global_mgmt`, one atomic node counter).
    /// The first node of a domain creates it and iceoryx2 deliberately never removes
    /// it, so it outlives every process; it is harmless and reused by the next run.
    pub fn marker(&self) -> Option<PathBuf> {
        let mut found = Vec::new();
        collect_prefixed(Path::new(SHM_DIR), &self.prefix(), false, &mut found);
        found.into_iter().find(|p| is_marker(p))
    }

    /// Removes [`Domain::marker`] when the domain has no node and no other file left,
    /// so short-lived domains (tests) do not pile up in `/dev/shm`. Returns whether a
    /// marker was removed. Only call it when no process can be starting in this domain
    /// at the same time: a process opening the domain right now could lose its count.
    pub fn remove_marker(&self) -> Result<bool, DomainError> {
        let counts = self.node_counts()?;
        if counts != NodeCounts::default() || self.has_leftovers() {
            return Ok(false);
        }
        match self.marker() {
            Some(path) => Ok(std::fs::remove_file(path).is_ok()),
            None => Ok(false),
        }
    }

    /// Last resort after crashes: when no node of the domain is alive, reaps the dead
    /// ones and then deletes whatever files of the domain remain (both under
    /// `/dev/shm` and iceoryx2's root, plus the marker). iceoryx2 cannot remove a node
    /// killed in the middle of creating a service (its details are gone, its monitor
    /// stays): this can. Returns how many files were deleted; refuses (`Ok(0)`, nothing
    /// touched) while a node is alive. Like [`Domain::remove_marker`], only for a
    /// domain in which no process is starting right now.
    pub fn purge_if_idle(&self) -> Result<usize, DomainError> {
        if self.node_counts()?.alive > 0 {
            return Ok(0);
        }
        self.cleanup_dead_nodes()?;
        if self.node_counts()?.alive > 0 {
            return Ok(0);
        }
        let mut files = self.leftovers();
        files.extend(self.marker());
        let node_dir = PathBuf::from(self.config.global.node_dir().to_string());
        let mut removed = 0;
        for f in &files {
            if std::fs::remove_file(f).is_ok() {
                removed += 1;
            }
            // A node's own directory (`nodes/<node id>/`) goes once it is empty;
            // remove_dir refuses non-empty ones.
            if let Some(dir) = f.parent()
                && dir.parent() == Some(node_dir.as_path())
            {
                let _ = std::fs::remove_dir(dir);
            }
        }
        Ok(removed)
    }

    /// Whether [`Domain::leftovers`] is non-empty.
    pub fn has_leftovers(&self) -> bool {
        !self.leftovers().is_empty()
    }
}

/// The names of every pushq domain with a file on this host (in `/dev/shm` or under
/// iceoryx2's root), sorted: what `pushq.<name>.` prefixes are found.
pub fn domains_on_host() -> Vec<String> {
    let root = PathBuf::from(
        iceoryx2::config::Config::default()
            .global
            .root_path()
            .to_string(),
    );
    let mut found = Vec::new();
    collect_prefixed(Path::new(SHM_DIR), "pushq.", false, &mut found);
    collect_prefixed(&root, "pushq.", true, &mut found);
    let mut names: Vec<String> = found
        .iter()
        .filter_map(|p| {
            let name = p.file_name()?.to_str()?.strip_prefix("pushq.")?;
            let domain = name.split('.').next()?;
            Domain::from_name(domain).ok().map(|_| domain.to_string())
        })
        .collect();
    names.sort();
    names.dedup();
    names
}

/// iceoryx2 installs its signal handlers on its first signal check, and they catch
/// SIGTSTP, SIGTTIN, SIGTTOU and SIGCONT too: Ctrl-Z would not stop the process, and a
/// SIGCONT could overwrite a pending termination request in iceoryx2's one-signal slot.
/// This makes that first check happen now, then puts the default dispositions back.
fn restore_job_control(node: &Node<ipc::Service>) {
    // The check consumes a termination request caught by an earlier node: raise it again.
    if let Err(NodeWaitFailure::TerminationRequest) = node.wait(core::time::Duration::ZERO) {
        // SAFETY: plain syscall; iceoryx2's handler records the signal.
        unsafe { libc::raise(libc::SIGTERM) };
    }
    for signal in [libc::SIGTSTP, libc::SIGTTIN, libc::SIGTTOU, libc::SIGCONT] {
        // SAFETY: plain syscall restoring a default disposition.
        unsafe { libc::signal(signal, libc::SIG_DFL) };
    }
}

/// Alive / dead / other nodes of a domain.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct NodeCounts {
    pub alive: usize,
    pub dead: usize,
    pub other: usize,
}

fn is_marker(path: &Path) -> bool {
    path.extension().is_some_and(|e| e == "global_mgmt")
}

/// Files under `dir` whose name starts with `prefix`, recursing into subdirectories
/// when `recurse` (iceoryx2 keeps one directory per node under `nodes/`).
fn collect_prefixed(dir: &Path, prefix: &str, recurse: bool, out: &mut Vec<PathBuf>) {
    let Ok(entries) = std::fs::read_dir(dir) else {
        return;
    };
    for entry in entries.flatten() {
        let path = entry.path();
        let name = entry.file_name();
        if name.to_string_lossy().starts_with(prefix) {
            out.push(path.clone());
        }
        if recurse && entry.file_type().map(|t| t.is_dir()).unwrap_or(false) {
            collect_prefixed(&path, prefix, true, out);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_are_validated() {
        assert!(Domain::from_name("test_1-a").is_ok());
        assert!(Domain::from_name(&"a".repeat(32)).is_ok());
        for bad in ["", "a.b", "a/b", "a b", "é", &"a".repeat(33)] {
            let err = Domain::from_name(bad).unwrap_err();
            assert_eq!(err, DomainError::InvalidName(bad.to_string()));
            assert!(!err.to_string().contains('\n'));
        }
    }

    #[test]
    fn prefix_is_unique_per_name() {
        let d = Domain::from_name("ab").unwrap();
        assert_eq!(d.config().global.prefix.to_string(), "pushq.ab.");
        assert!(!"pushq.ab_c.".starts_with(&d.prefix()));
    }
}
