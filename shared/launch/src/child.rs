//! One supervised child: spawned in its own process group with a parent-death signal, its
//! output forwarded line by line prefixed with its name, its exit described, and the
//! bookkeeping of its restart policy (budget, exponential backoff up to a cap).

use std::collections::VecDeque;
use std::ffi::OsString;
use std::fmt;
use std::io::{self, BufRead, BufReader, Read, Write};
use std::os::unix::process::{CommandExt, ExitStatusExt};
use std::process::{Child, Command, ExitStatus, Stdio};
use std::sync::Arc;
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use tracing::{info, warn};

use crate::file::{ProcessSpec, RestartPolicy};

/// Which output of a child a line came from.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Stream {
    Stdout,
    Stderr,
}

/// Receives every output line of every child: `(child name, stream, line without newline)`.
pub type LogSink = Arc<dyn Fn(&str, Stream, &str) + Send + Sync>;

/// Prints `[name] line` to the supervisor's stdout or stderr, matching the child's stream.
pub fn print_sink() -> LogSink {
    Arc::new(|name, stream, line| {
        // A closed terminal must not kill the supervisor: write errors are dropped.
        let _ = match stream {
            Stream::Stdout => writeln!(io::stdout().lock(), "[{name}] {line}"),
            Stream::Stderr => writeln!(io::stderr().lock(), "[{name}] {line}"),
        };
    })
}

/// How a child ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ExitReport(pub ExitStatus);

impl ExitReport {
    /// A non-zero exit or a death by signal.
    pub fn is_failure(&self) -> bool {
        !self.0.success()
    }

    pub fn code(&self) -> Option<i32> {
        self.0.code()
    }

    pub fn signal(&self) -> Option<i32> {
        self.0.signal()
    }
}

impl fmt::Display for ExitReport {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match (self.0.code(), self.0.signal()) {
            (Some(code), _) => write!(f, "status {code}"),
            (None, Some(sig)) => write!(f, "signal {sig} ({})", signal_name(sig)),
            (None, None) => write!(f, "{}", self.0),
        }
    }
}

fn signal_name(sig: i32) -> &'static str {
    match sig {
        libc::SIGHUP => "SIGHUP",
        libc::SIGINT => "SIGINT",
        libc::SIGQUIT => "SIGQUIT",
        libc::SIGILL => "SIGILL",
        libc::SIGABRT => "SIGABRT",
        libc::SIGBUS => "SIGBUS",
        libc::SIGFPE => "SIGFPE",
        libc::SIGKILL => "SIGKILL",
        libc::SIGSEGV => "SIGSEGV",
        libc::SIGPIPE => "SIGPIPE",
        libc::SIGTERM => "SIGTERM",
        _ => "other",
    }
}

/// What the restart policy says after an exit.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Decision {
    /// Start again after `after`; this is restart number `attempt` of at most `max`
    /// within the restart window.
    Restart {
        attempt: u32,
        max: u32,
        after: Duration,
    },
    /// The pipeline must stop; `reason` is the end of the one-line message.
    Stop { reason: String },
}

/// A child failed to start.
/// The cause is part of the message, not a `source()`: printed once in `{:#}` chains.
#[derive(Debug, thiserror::Error)]
#[error("{name}: cannot start {program}: {error}")]
pub struct SpawnError {
    pub name: String,
    pub program: String,
    pub error: io::Error,
}

struct Running {
    child: Child,
    readers: Vec<JoinHandle<()>>,
}

/// One process of the pipeline across its restarts.
pub struct SupervisedChild {
    spec: ProcessSpec,
    env: Vec<(OsString, OsString)>,
    sink: LogSink,
    running: Option<Running>,
    restarts: u32,
    restart_at: Option<Instant>,
    /// When the current (or last) run started.
    started_at: Option<Instant>,
    /// When the last run ended, while the process is down.
    pub(crate) exited_at: Option<Instant>,
    /// Restarts within the last `restart_window`, oldest first.
    recent_restarts: VecDeque<Instant>,
    /// Restarts in a row without a healthy run between them: the backoff's exponent.
    in_a_row: u32,
    /// After a restart, until the `ready` services are open again: the deadline.
    pub(crate) ready_by: Option<Instant>,
}

impl SupervisedChild {
    /// `env` is added to the supervisor's environment (e.g. `PUSHQ_DOMAIN`).
    pub fn new(
        spec: ProcessSpec,
        env: Vec<(OsString, OsString)>,
        sink: LogSink,
    ) -> SupervisedChild {
        SupervisedChild {
            spec,
            env,
            sink,
            running: None,
            restarts: 0,
            restart_at: None,
            started_at: None,
            exited_at: None,
            recent_restarts: VecDeque::new(),
            in_a_row: 0,
            ready_by: None,
        }
    }

    /// Adds `key=value` to the child's environment from its next start on.
    pub fn set_env(&mut self, key: impl Into<OsString>, value: impl Into<OsString>) {
        self.env.push((key.into(), value.into()));
    }

    pub fn name(&self) -> &str {
        &self.spec.name
    }

    pub fn spec(&self) -> &ProcessSpec {
        &self.spec
    }

    /// Restarts done so far.
    pub fn restarts(&self) -> u32 {
        self.restarts
    }

    pub fn pid(&self) -> Option<u32> {
        self.running.as_ref().map(|r| r.child.id())
    }

    pub fn is_running(&self) -> bool {
        self.running.is_some()
    }

    /// How long the current run has lasted at `now`.
    pub fn running_for(&self, now: Instant) -> Option<Duration> {
        self.started_at
            .filter(|_| self.is_running())
            .map(|t| now.saturating_duration_since(t))
    }

    /// When a scheduled restart is due.
    pub fn restart_at(&self) -> Option<Instant> {
        self.restart_at
    }

    /// Since when the process is down: from its exit until it runs again and, if it has
    /// `ready` services, until they are open again.
    pub fn down_since(&self) -> Option<Instant> {
        self.exited_at
    }

    /// Restarts counted against the budget now: those within the restart window, or
    /// those in a row without a healthy run, whichever is more.
    pub fn budget_used(&self) -> u32 {
        (self.recent_restarts.len() as u32).max(self.in_a_row)
    }

    /// Moves the deadlines of a pending restart and readiness wait `by` later: the time
    /// the pipeline was paused (Ctrl-Z) does not count.
    pub(crate) fn postpone(&mut self, by: Duration) {
        for t in [&mut self.restart_at, &mut self.ready_by]
            .into_iter()
            .flatten()
        {
            *t += by;
        }
    }

    pub fn cancel_restart(&mut self) {
        self.restart_at = None;
    }

    /// Starts the program. The child gets its own process group (so a terminal's Ctrl-C
    /// reaches only the supervisor, which then stops children in order) and SIGKILL as
    /// parent-death signal.
    ///
    /// Linux sends the parent-death signal when the *thread* that forked exits: call this
    /// from a thread that lives as long as the supervisor (its main thread).
    pub fn spawn(&mut self) -> Result<u32, SpawnError> {
        let spec = &self.spec;
        let mut cmd = Command::new(&spec.program);
        cmd.args(&spec.args)
            .envs(self.env.iter().map(|(k, v)| (k, v)))
            .stdin(Stdio::null())
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .process_group(0);
        let parent = std::process::id() as libc::pid_t;
        // Built before the fork: the child only makes the syscalls.
        let cpus = (!spec.cpus.is_empty()).then(|| cpu_set(&spec.cpus));
        let fifo = spec.priority.map(|level| libc::sched_param {
            sched_priority: level,
        });
        // SAFETY: only async-signal-safe calls between fork and exec.
        unsafe {
            cmd.pre_exec(move || {
                // Set here, before exec, so that every thread the program starts inherits
                // them. A refusal leaves the defaults; the parent checks and warns.
                if let Some(set) = &cpus {
                    libc::sched_setaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), set);
                }
                if let Some(param) = &fifo {
                    libc::sched_setscheduler(0, libc::SCHED_FIFO, param);
                }
                if libc::prctl(
                    libc::PR_SET_PDEATHSIG,
                    libc::SIGKILL as libc::c_ulong,
                    0,
                    0,
                    0,
                ) != 0
                {
                    return Err(io::Error::last_os_error());
                }
                // The parent may have died before prctl: then nobody would send the signal.
                if libc::getppid() != parent {
                    libc::_exit(1);
                }
                // The supervisor blocks its termination signals, and a supervisor started in the
                // background of a script inherits SIGINT ignored: children start with neither.
                for sig in [libc::SIGINT, libc::SIGTERM, libc::SIGHUP, libc::SIGQUIT] {
                    libc::signal(sig, libc::SIG_DFL);
                }
                let mut set: libc::sigset_t = std::mem::zeroed();
                libc::sigemptyset(&mut set);
                libc::pthread_sigmask(libc::SIG_SETMASK, &set, std::ptr::null_mut());
                Ok(())
            });
        }
        let mut child = cmd.spawn().map_err(|error| SpawnError {
            name: spec.name.clone(),
            program: spec.program.display().to_string(),
            error,
        })?;
        let mut readers = Vec::with_capacity(2);
        if let Some(out) = child.stdout.take() {
            readers.push(self.forward(out, Stream::Stdout));
        }
        if let Some(err) = child.stderr.take() {
            readers.push(self.forward(err, Stream::Stderr));
        }
        let pid = child.id();
        self.check_placement(pid);
        info!(
            "started {} (pid {pid}){}",
            spec.name,
            if self.restarts > 0 {
                format!(" after {} restart(s)", self.restarts)
            } else {
                String::new()
            }
        );
        self.running = Some(Running { child, readers });
        self.restart_at = None;
        self.started_at = Some(Instant::now());
        if self.spec.ready.is_empty() {
            self.exited_at = None;
        }
        Ok(pid)
    }

    /// Warns when the child did not get its `cpus` or `priority` (SCHED_FIFO needs
    /// CAP_SYS_NICE or an RLIMIT_RTPRIO): once per supervisor for the priority, since
    /// every restart would say the same.
    fn check_placement(&self, pid: u32) {
        let pid = pid as libc::pid_t;
        if let Some(level) = self.spec.priority {
            // SAFETY: plain syscall on our own child, not yet reaped.
            let policy = unsafe { libc::sched_getscheduler(pid) };
            if policy != libc::SCHED_FIFO
                && policy >= 0
                && !FIFO_REFUSED.swap(true, std::sync::atomic::Ordering::Relaxed)
            {
                warn!(
                    "{}: priority = {level}: SCHED_FIFO not permitted (needs CAP_SYS_NICE or an rtprio limit, e.g. `ulimit -r 99`); running with normal scheduling",
                    self.spec.name
                );
            }
        }
        if !self.spec.cpus.is_empty() {
            // SAFETY: cpu_set_t is plain data; the syscall fills it for our own child.
            let got = unsafe {
                let mut set: libc::cpu_set_t = std::mem::zeroed();
                let rc =
                    libc::sched_getaffinity(pid, std::mem::size_of::<libc::cpu_set_t>(), &mut set);
                (rc == 0).then_some(set)
            };
            let want = cpu_set(&self.spec.cpus);
            if let Some(got) = got
                && !cpu_sets_equal(&got, &want)
            {
                warn!(
                    "{}: cpus = {:?} not applied (outside the supervisor's own CPU set?); running on any CPU",
                    self.spec.name, self.spec.cpus
                );
            }
        }
    }

    fn forward(&self, pipe: impl Read + Send + 'static, stream: Stream) -> JoinHandle<()> {
        let name = self.spec.name.clone();
        let sink = self.sink.clone();
        std::thread::Builder::new()
            .name(format!("log-{name}"))
            .spawn(move || {
                let mut reader = BufReader::new(pipe);
                let mut buf = Vec::new();
                loop {
                    buf.clear();
                    match reader.read_until(b'\n', &mut buf) {
                        Ok(0) | Err(_) => break,
                        Ok(_) => {
                            while matches!(buf.last(), Some(b'\n' | b'\r')) {
                                buf.pop();
                            }
                            sink(&name, stream, &String::from_utf8_lossy(&buf));
                        }
                    }
                }
            })
            .expect("cannot start a log forwarding thread")
    }

    /// Sends `signal` to the child's process group, if it runs.
    pub fn signal(&self, signal: libc::c_int) {
        if let Some(pid) = self.pid() {
            // SAFETY: plain syscall; the group id is the pid of a child not yet reaped.
            unsafe {
                libc::kill(-(pid as libc::pid_t), signal);
            }
        }
    }

    /// Reaps the child if it exited, without blocking. Whatever it left in its process
    /// group is killed first, while the group id cannot be reused.
    pub fn try_reap(&mut self) -> Option<ExitReport> {
        let running = self.running.as_mut()?;
        let pid = running.child.id() as libc::pid_t;
        // SAFETY: siginfo_t is plain data; WNOWAIT leaves the zombie in place.
        let exited = unsafe {
            let mut info: libc::siginfo_t = std::mem::zeroed();
            let rc = libc::waitid(
                libc::P_PID,
                pid as libc::id_t,
                &mut info,
                libc::WEXITED | libc::WNOHANG | libc::WNOWAIT,
            );
            rc == 0 && info.si_pid() == pid
        };
        if !exited {
            return None;
        }
        // SAFETY: plain syscall; the leader is a zombie, so its group id is still reserved.
        unsafe {
            libc::kill(-pid, libc::SIGKILL);
        }
        let status = match running.child.try_wait() {
            Ok(Some(status)) => status,
            // Exited per waitid: a blocking wait returns at once.
            _ => running.child.wait().ok()?,
        };
        let Running { readers, .. } = self.running.take()?;
        join_readers(readers);
        self.exited_at.get_or_insert_with(Instant::now);
        Some(ExitReport(status))
    }

    /// Blocks until the child exits (after a SIGKILL) and reaps it.
    pub fn wait_reap(&mut self) -> Option<ExitReport> {
        loop {
            self.running.as_ref()?;
            if let Some(exit) = self.try_reap() {
                return Some(exit);
            }
            std::thread::sleep(Duration::from_millis(5));
        }
    }

    /// Applies the restart policy to an exit and schedules the restart, if any. The budget
    /// is `max_restarts` within `restart_window` (like systemd's `StartLimitBurst` within
    /// `StartLimitIntervalSec`), and also `max_restarts` in a row without a run of
    /// `healthy_after`: a crash loop ends however slowly it loops. The delay doubles over
    /// restarts in a row up to `max_backoff`; a healthy run starts both over.
    pub fn on_exit(&mut self, exit: ExitReport, now: Instant) -> Decision {
        let spec = &self.spec;
        let wants_restart = match spec.restart {
            RestartPolicy::Never => false,
            RestartPolicy::OnFailure => exit.is_failure(),
            RestartPolicy::Always => true,
        };
        if !wants_restart {
            let reason = if spec.restart == RestartPolicy::OnFailure {
                format!(
                    "restart = {}, nothing failed: stopping the pipeline",
                    spec.restart
                )
            } else {
                format!("restart = {}: stopping the pipeline", spec.restart)
            };
            return Decision::Stop { reason };
        }
        if self
            .started_at
            .is_some_and(|t| now.saturating_duration_since(t) >= spec.healthy_after)
        {
            self.in_a_row = 0;
        }
        while self
            .recent_restarts
            .front()
            .is_some_and(|&t| now.saturating_duration_since(t) >= spec.restart_window)
        {
            self.recent_restarts.pop_front();
        }
        if self.recent_restarts.len() >= spec.max_restarts as usize {
            return Decision::Stop {
                reason: format!(
                    "restart = {}, {} of {} restarts used within {} s: stopping the pipeline",
                    spec.restart,
                    self.recent_restarts.len(),
                    spec.max_restarts,
                    spec.restart_window.as_secs_f64()
                ),
            };
        }
        if self.in_a_row >= spec.max_restarts {
            return Decision::Stop {
                reason: format!(
                    "restart = {}, {} of {} restarts used in a row, none running {} s (healthy_after_s): stopping the pipeline",
                    spec.restart,
                    self.in_a_row,
                    spec.max_restarts,
                    spec.healthy_after.as_secs_f64()
                ),
            };
        }
        let after = spec
            .backoff
            .saturating_mul(1u32 << self.in_a_row.min(20))
            .min(spec.max_backoff);
        self.in_a_row += 1;
        self.restarts += 1;
        self.recent_restarts.push_back(now);
        self.restart_at = Some(now + after);
        Decision::Restart {
            attempt: self.budget_used(),
            max: spec.max_restarts,
            after,
        }
    }
}

impl Drop for SupervisedChild {
    /// A child must never outlive its supervisor object, even on an early return.
    fn drop(&mut self) {
        if self.is_running() {
            warn!("{} still running when dropped: SIGKILL", self.spec.name);
            self.signal(libc::SIGKILL);
            self.wait_reap();
        }
    }
}

/// Whether a refused SCHED_FIFO was already reported.
static FIFO_REFUSED: std::sync::atomic::AtomicBool = std::sync::atomic::AtomicBool::new(false);

fn cpu_set(cpus: &[usize]) -> libc::cpu_set_t {
    // SAFETY: cpu_set_t is plain data; CPU_SET stays within it (numbers < CPU_SETSIZE,
    // checked when the launch file was read).
    unsafe {
        let mut set: libc::cpu_set_t = std::mem::zeroed();
        for &c in cpus {
            libc::CPU_SET(c, &mut set);
        }
        set
    }
}

fn cpu_sets_equal(a: &libc::cpu_set_t, b: &libc::cpu_set_t) -> bool {
    (0..libc::CPU_SETSIZE as usize)
        .all(|c| unsafe { libc::CPU_ISSET(c, a) == libc::CPU_ISSET(c, b) })
}

/// Lets forwarding threads print the last lines; one kept alive by a grandchild holding
/// the pipe is left behind rather than blocking the supervisor.
fn join_readers(readers: Vec<JoinHandle<()>>) {
    let deadline = Instant::now() + Duration::from_millis(500);
    for reader in readers {
        while !reader.is_finished() && Instant::now() < deadline {
            std::thread::sleep(Duration::from_millis(2));
        }
        if reader.is_finished() {
            let _ = reader.join();
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::path::PathBuf;

    fn child(max_restarts: u32, window_s: u64) -> SupervisedChild {
        SupervisedChild::new(
            ProcessSpec {
                name: "tracker".into(),
                program: PathBuf::from("/bin/false"),
                args: vec![],
                ready: vec![],
                ready_timeout: Duration::from_secs(10),
                restart: RestartPolicy::OnFailure,
                max_restarts,
                restart_window: Duration::from_secs(window_s),
                backoff: Duration::from_millis(500),
                max_backoff: Duration::from_secs(5),
                healthy_after: Duration::from_secs(10),
                cpus: vec![],
                priority: None,
            },
            vec![],
            print_sink(),
        )
    }

    /// A SIGKILL: a failure.
    fn killed() -> ExitReport {
        ExitReport(ExitStatus::from_raw(9))
    }

    fn delay(d: &Decision) -> Option<Duration> {
        match d {
            Decision::Restart { after, .. } => Some(*after),
            Decision::Stop { .. } => None,
        }
    }

    #[test]
    fn the_backoff_doubles_in_a_row_and_starts_over_after_a_healthy_run() {
        let mut c = child(10, 60);
        let t0 = Instant::now();
        let ms = Duration::from_millis;
        // Three quick failures in a row: 0.5, 1, 2 s.
        c.started_at = Some(t0);
        assert_eq!(delay(&c.on_exit(killed(), t0 + ms(100))), Some(ms(500)));
        c.started_at = Some(t0 + ms(600));
        assert_eq!(delay(&c.on_exit(killed(), t0 + ms(700))), Some(ms(1000)));
        c.started_at = Some(t0 + ms(1700));
        assert_eq!(delay(&c.on_exit(killed(), t0 + ms(1800))), Some(ms(2000)));
        // Then 10 s of healthy running: the first delay again.
        c.started_at = Some(t0 + ms(3800));
        assert_eq!(delay(&c.on_exit(killed(), t0 + ms(13_800))), Some(ms(500)));
    }

    #[test]
    fn the_budget_counts_restarts_within_the_window_only() {
        let mut c = child(3, 60);
        let t0 = Instant::now();
        let s = Duration::from_secs;
        for k in 0..3 {
            c.started_at = Some(t0 + s(k * 5));
            assert!(delay(&c.on_exit(killed(), t0 + s(k * 5 + 1))).is_some());
        }
        // A 4th within the minute ends the pipeline, with the numbers in the reason.
        c.started_at = Some(t0 + s(20));
        match c.on_exit(killed(), t0 + s(21)) {
            Decision::Stop { reason } => {
                assert!(
                    reason.contains("3 of 3 restarts used within 60 s"),
                    "{reason}"
                )
            }
            d => panic!("expected a stop, got {d:?}"),
        }
        // Minutes of healthy running later, the old restarts are out of the window.
        let mut c = child(3, 60);
        for k in 0..3 {
            c.started_at = Some(t0 + s(k * 5));
            c.on_exit(killed(), t0 + s(k * 5 + 1));
        }
        c.started_at = Some(t0 + s(20));
        let d = c.on_exit(killed(), t0 + s(200));
        assert_eq!(delay(&d), Some(Duration::from_millis(500)));
        assert!(
            matches!(
                d,
                Decision::Restart {
                    attempt: 1,
                    max: 3,
                    ..
                }
            ),
            "{d:?}"
        );
    }
    #[test]
    fn the_backoff_stops_doubling_at_its_cap() {
        let mut c = child(20, 60);
        let t0 = Instant::now();
        let ms = Duration::from_millis;
        let mut at = t0;
        let mut delays = Vec::new();
        for _ in 0..8 {
            c.started_at = Some(at);
            let d = delay(&c.on_exit(killed(), at + ms(100))).unwrap();
            delays.push(d.as_millis());
            at += ms(100) + d;
        }
        assert_eq!(delays, [500, 1000, 2000, 4000, 5000, 5000, 5000, 5000]);
    }

    #[test]
    fn unhealthy_runs_use_the_budget_however_slowly_they_loop() {
        // A restart every 70 s never has 3 within one minute, but none of the runs was
        // healthy (10 s): the 4th failure in a row ends the pipeline.
        let mut c = child(3, 60);
        let t0 = Instant::now();
        let s = Duration::from_secs;
        for k in 0..3 {
            c.started_at = Some(t0 + s(k * 70));
            let d = c.on_exit(killed(), t0 + s(k * 70 + 2));
            assert!(
                matches!(d, Decision::Restart { attempt, .. } if attempt == k as u32 + 1),
                "{d:?}"
            );
        }
        c.started_at = Some(t0 + s(210));
        match c.on_exit(killed(), t0 + s(212)) {
            Decision::Stop { reason } => assert_eq!(
                reason,
                "restart = on-failure, 3 of 3 restarts used in a row, none running 10 s (healthy_after_s): stopping the pipeline"
            ),
            d => panic!("expected a stop, got {d:?}"),
        }
    }
}
