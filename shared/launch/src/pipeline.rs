//! The pipeline: children started in launch-file order, each waited for until its `ready`
//! services exist, watched and restarted per policy, paused and resumed together (Ctrl-Z,
//! `fg`), and stopped in reverse order (SIGINT, then SIGKILL after the grace period, or at
//! once on a second termination signal).

use std::ffi::OsString;
use std::fmt;
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use tracing::{error, info, warn};

use crate::child::{Decision, ExitReport, LogSink, SpawnError, SupervisedChild};
use crate::file::LaunchFile;
use crate::signals::{SignalWaiter, Termination, Wake};
use crate::status::DownProcess;

/// Environment variable that tells every child its iceoryx2 domain.
pub use pushq_messages::DOMAIN_ENV;
/// Environment variable that tells every child the supervisor's pid: a supervisor that
/// finds it set to a running supervisor refuses to start (no nesting without end).
pub const SUPERVISOR_ENV: &str = "PUSHQ_SUPERVISOR_PID";

/// Longest sleep between two polls of the children when no SIGCHLD wakes the waiter
/// (a test thread) and between two readiness checks.
const POLL: Duration = Duration::from_millis(20);

/// What the pipeline needs from the iceoryx2 domain.
pub trait DomainHooks {
    /// Whether a live process of process group `group` (a child and whatever it started)
    /// has the publish-subscribe service `service` open. Not mere existence: after a
    /// restart the service still exists, kept open by its subscribers.
    fn service_opened_by(&self, service: &str, group: u32) -> Result<bool, String>;
    /// Removes what dead nodes of the domain left behind (before a (re)start, after a stop).
    fn cleanup_dead_nodes(&self);
    /// The same cleanup on a thread of its own, started when a child exits: its wait for
    /// another process's cleanup (up to a second) then overlaps the restart's backoff
    /// instead of blocking the supervisor's loop. `None`: the restart cleans up itself.
    fn cleanup_in_background(&self) -> Option<JoinHandle<()>> {
        None
    }
}

/// For pipelines that need no domain: no cleanup, and any readiness check fails.
pub struct NoDomain;

impl DomainHooks for NoDomain {
    fn service_opened_by(&self, service: &str, _group: u32) -> Result<bool, String> {
        Err(format!(
            "no iceoryx2 domain to look for service {service:?} in"
        ))
    }

    fn cleanup_dead_nodes(&self) {}
}

/// The pipeline could not be started.
#[derive(Debug, thiserror::Error)]
pub enum StartError {
    #[error(transparent)]
    Spawn(#[from] SpawnError),
    #[error("{name} did not create {missing} within {secs:.1} s (ready = {ready:?})", missing = missing.join(", "), secs = timeout.as_secs_f64())]
    NotReady {
        name: String,
        missing: Vec<String>,
        ready: Vec<String>,
        timeout: Duration,
    },
    #[error("{name} exited with {exit} before it was ready (waiting for {missing})", missing = missing.join(", "))]
    ExitedBeforeReady {
        name: String,
        exit: ExitReport,
        missing: Vec<String>,
    },
    #[error("{name}: cannot check readiness: {message}")]
    ReadinessCheck { name: String, message: String },
    #[error("{0} received while starting the pipeline")]
    Interrupted(Termination),
}

/// A child exited and its restart policy says the pipeline ends.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Ended {
    pub name: String,
    /// `None` when the child could not even be restarted.
    pub exit: Option<ExitReport>,
    pub reason: String,
}

impl Ended {
    /// A failure (non-zero exit, death by signal, failed restart) rather than a finished run.
    pub fn is_failure(&self) -> bool {
        self.exit.is_none_or(|e| e.is_failure())
    }
}

impl fmt::Display for Ended {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match &self.exit {
            Some(exit) => write!(f, "{} exited with {exit}; {}", self.name, self.reason),
            None => write!(f, "{}: {}", self.name, self.reason),
        }
    }
}

/// How [`Pipeline::stop`] went.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct StopReport {
    /// Children that needed SIGKILL (grace period over or second termination signal).
    pub killed: Vec<String>,
    /// Whether a second termination signal cut the grace periods short.
    pub hurried: bool,
}

/// The `ready` services of `child` that no process of its group has open yet.
fn missing_services(
    hooks: &dyn DomainHooks,
    child: &SupervisedChild,
) -> Result<Vec<String>, String> {
    let Some(group) = child.pid() else {
        return Ok(child.spec().ready.clone());
    };
    let mut missing = Vec::new();
    for service in &child.spec().ready {
        if !hooks.service_opened_by(service, group)? {
            missing.push(service.clone());
        }
    }
    Ok(missing)
}

/// Readiness after a restart, checked without blocking the loop: once the services are
/// open the child is ready again; past its `ready_timeout` it is SIGKILLed, and that exit
/// goes through its restart policy like any other failure.
fn check_ready_again(hooks: &dyn DomainHooks, child: &mut SupervisedChild, now: Instant) {
    let Some(deadline) = child.ready_by else {
        return;
    };
    if !child.is_running() {
        child.ready_by = None;
        return;
    }
    let missing = match missing_services(hooks, child) {
        Ok(missing) => missing,
        Err(message) => {
            warn!("{}: cannot check readiness: {message}", child.name());
            return;
        }
    };
    let spec = child.spec();
    if missing.is_empty() {
        // Now, not the loop's `now`: the restart may have happened after it was taken.
        let took = child.running_for(Instant::now()).unwrap_or_default();
        info!(
            "{} ready again after restart {} ({} ms): {}",
            spec.name,
            child.restarts(),
            took.as_millis(),
            spec.ready.join(", ")
        );
        child.ready_by = None;
        child.exited_at = None;
    } else if now >= deadline {
        warn!(
            "{} did not create {} within {:.1} s of its restart: SIGKILL",
            spec.name,
            missing.join(", "),
            spec.ready_timeout.as_secs_f64()
        );
        child.ready_by = None;
        child.signal(libc::SIGKILL);
    }
}

/// All children of one launch file, in start order.
pub struct Pipeline {
    children: Vec<SupervisedChild>,
    grace: Duration,
    /// The dead-node cleanup started at an exit, while it runs: restarts wait for it.
    cleanup: Option<JoinHandle<()>>,
    /// Another exit came while it ran: one more cleanup once it is done.
    cleanup_again: bool,
    /// The hooks clean up in the background: a restart need not clean up itself.
    background_cleanup: bool,
}

impl Pipeline {
    /// Children of `launch`, each with `PUSHQ_DOMAIN=domain`; nothing starts yet.
    pub fn new(launch: &LaunchFile, domain: &str, sink: LogSink) -> Pipeline {
        let env = vec![(OsString::from(DOMAIN_ENV), OsString::from(domain))];
        Pipeline {
            children: launch
                .processes
                .iter()
                .map(|spec| SupervisedChild::new(spec.clone(), env.clone(), sink.clone()))
                .collect(),
            grace: launch.grace_period,
            cleanup: None,
            cleanup_again: false,
            background_cleanup: false,
        }
    }

    /// Adds `key=value` to every child's environment (before [`Pipeline::start`]).
    pub fn set_env(&mut self, key: &str, value: &str) {
        for child in &mut self.children {
            child.set_env(key, value);
        }
    }

    pub fn children(&self) -> &[SupervisedChild] {
        &self.children
    }

    /// Starts every child in order; a child with `ready` services must create them all in
    /// the domain within its timeout before the next one starts. On error the caller stops
    /// what was started ([`Pipeline::stop`]).
    pub fn start(
        &mut self,
        hooks: &dyn DomainHooks,
        signals: &SignalWaiter,
    ) -> Result<(), StartError> {
        for i in 0..self.children.len() {
            hooks.cleanup_dead_nodes();
            self.children[i].spawn()?;
            let spec = self.children[i].spec().clone();
            if spec.ready.is_empty() {
                continue;
            }
            let mut deadline = Instant::now() + spec.ready_timeout;
            loop {
                let child = &mut self.children[i];
                let missing = missing_services(hooks, child).map_err(|message| {
                    StartError::ReadinessCheck {
                        name: spec.name.clone(),
                        message,
                    }
                })?;
                if missing.is_empty() {
                    info!("{} ready: {}", spec.name, spec.ready.join(", "));
                    break;
                }
                if let Some(exit) = child.try_reap() {
                    return Err(StartError::ExitedBeforeReady {
                        name: spec.name,
                        exit,
                        missing,
                    });
                }
                let now = Instant::now();
                if now >= deadline {
                    return Err(StartError::NotReady {
                        name: spec.name,
                        missing,
                        ready: spec.ready,
                        timeout: spec.ready_timeout,
                    });
                }
                match signals.wait((deadline - now).min(POLL)) {
                    Wake::Termination(t) => return Err(StartError::Interrupted(t)),
                    Wake::Suspend => deadline += self.suspend(signals),
                    Wake::Continued => self.resume(Duration::ZERO),
                    _ => {}
                }
            }
        }
        Ok(())
    }

    /// Ctrl-Z: SIGTSTP to every child's process group, then the supervisor stops itself
    /// as a shell expects of a job; once continued (`fg`), SIGCONT to every child, and
    /// pending restart and readiness deadlines move by the pause. Returns the pause.
    pub fn suspend(&mut self, signals: &SignalWaiter) -> Duration {
        for child in &self.children {
            child.signal(libc::SIGTSTP);
        }
        info!("SIGTSTP: pipeline paused (`fg` or SIGCONT resumes it)");
        let paused = signals.stop_this_process();
        info!("pipeline resumed after {:.1} s", paused.as_secs_f64());
        self.resume(paused);
        paused
    }

    /// SIGCONT to every child (the supervisor was continued), and pending deadlines moved
    /// by `paused`, the time the pipeline stood still.
    pub fn resume(&mut self, paused: Duration) {
        for child in &mut self.children {
            child.signal(libc::SIGCONT);
            child.postpone(paused);
        }
    }

    /// The processes that are down now, with how long and what their restart is at.
    pub fn down(&self, now: Instant) -> Vec<DownProcess> {
        self.children
            .iter()
            .filter_map(|c| {
                let since = c.down_since()?;
                Some(DownProcess {
                    name: c.name().to_string(),
                    down_for: now.saturating_duration_since(since),
                    restart_in: c.restart_at().map(|at| at.saturating_duration_since(now)),
                    restart: c.budget_used(),
                    max_restarts: c.spec().max_restarts,
                })
            })
            .collect()
    }

    /// Reaps exited children, applies their restart policy and performs due restarts.
    /// Returns the exit that ends the pipeline, if any.
    pub fn poll(&mut self, hooks: &dyn DomainHooks) -> Result<(), Ended> {
        let now = Instant::now();
        if self.cleanup.as_ref().is_some_and(JoinHandle::is_finished)
            && let Some(done) = self.cleanup.take()
        {
            let _ = done.join();
            if std::mem::take(&mut self.cleanup_again) {
                self.cleanup = hooks.cleanup_in_background();
            }
        }
        for child in &mut self.children {
            if let Some(exit) = child.try_reap() {
                match child.on_exit(exit, now) {
                    Decision::Restart {
                        attempt,
                        max,
                        after,
                    } => {
                        warn!(
                            "{} exited with {exit}; restarting in {} ms (restart {attempt} of {max})",
                            child.name(),
                            after.as_millis()
                        );
                        if self.cleanup.is_some() {
                            self.cleanup_again = true;
                        } else {
                            self.cleanup = hooks.cleanup_in_background();
                            self.background_cleanup |= self.cleanup.is_some();
                        }
                    }
                    Decision::Stop { reason } => {
                        return Err(Ended {
                            name: child.name().to_string(),
                            exit: Some(exit),
                            reason,
                        });
                    }
                }
            }
            if !child.is_running() && child.restart_at().is_some_and(|at| at <= now) {
                if self.cleanup.is_some() {
                    // Still removing what the dead process left: the restart waits for it.
                    continue;
                }
                if !self.background_cleanup {
                    hooks.cleanup_dead_nodes();
                }
                if let Err(e) = child.spawn() {
                    child.cancel_restart();
                    return Err(Ended {
                        name: child.name().to_string(),
                        exit: None,
                        reason: format!("restart failed ({}): stopping the pipeline", e.error),
                    });
                }
                if !child.spec().ready.is_empty() {
                    child.ready_by = Some(now + child.spec().ready_timeout);
                }
            }
            check_ready_again(hooks, child, now);
        }
        Ok(())
    }

    /// Whether a restarted child is still to create its `ready` services: the main loop
    /// then polls at [`POLL`] to notice it soon.
    pub fn awaiting_readiness(&self) -> bool {
        self.cleanup.is_some() || self.children.iter().any(|c| c.ready_by.is_some())
    }

    /// The earliest scheduled restart, so the main loop can sleep until then.
    pub fn next_restart(&self) -> Option<Instant> {
        self.children.iter().filter_map(|c| c.restart_at()).min()
    }

    /// Stops every running child in reverse start order: SIGINT to its process group, then
    /// SIGKILL once the grace period is over. A termination signal received meanwhile
    /// SIGKILLs every remaining child at once. Returns with no child left.
    pub fn stop(&mut self, signals: &SignalWaiter) -> StopReport {
        let mut report = StopReport::default();
        for child in self.children.iter_mut() {
            child.cancel_restart();
        }
        for i in (0..self.children.len()).rev() {
            if report.hurried {
                break;
            }
            let child = &mut self.children[i];
            if !child.is_running() {
                continue;
            }
            info!(
                "stopping {} (pid {}): SIGINT",
                child.name(),
                child.pid().unwrap_or(0)
            );
            child.signal(libc::SIGINT);
            let deadline = Instant::now() + self.grace;
            let mut stopped = false;
            loop {
                if let Some(exit) = child.try_reap() {
                    info!("{} stopped: {exit}", child.name());
                    stopped = true;
                    break;
                }
                let now = Instant::now();
                if now >= deadline {
                    warn!(
                        "{} did not stop within {:.1} s of SIGINT: SIGKILL",
                        child.name(),
                        self.grace.as_secs_f64()
                    );
                    break;
                }
                // Ctrl-Z while stopping is ignored: the stop goes on.
                if let Wake::Termination(t) = signals.wait((deadline - now).min(POLL)) {
                    warn!("second termination signal ({t}): SIGKILL to every child");
                    report.hurried = true;
                    break;
                }
            }
            if !stopped {
                child.signal(libc::SIGKILL);
                report.killed.push(child.name().to_string());
                if let Some(exit) = child.wait_reap() {
                    info!("{} killed: {exit}", child.name());
                }
            }
        }
        // After a second signal: everything left at once, then reap.
        for child in self.children.iter().rev().filter(|c| c.is_running()) {
            child.signal(libc::SIGKILL);
        }
        for child in self.children.iter_mut().rev() {
            if child.is_running() {
                report.killed.push(child.name().to_string());
                match child.wait_reap() {
                    Some(exit) => info!("{} killed: {exit}", child.name()),
                    None => error!("{} could not be reaped", child.name()),
                }
            }
        }
        // Done before the caller's own final cleanup of the domain, not beside it.
        if let Some(cleanup) = self.cleanup.take() {
            let _ = cleanup.join();
        }
        report
    }
}
