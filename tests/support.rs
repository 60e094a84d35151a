//! Helpers for the end-to-end tests: finding the built process binaries, running them,
//! and signalling them as a user's terminal would. [`netns`] makes two hosts on one
//! machine for the bridge.

pub mod netns;

use std::path::PathBuf;
use std::process::{Child, Command, Output};
use std::time::{Duration, Instant};

/// A pushq binary from the same build as the tests (`cargo build --release --bins`).
pub fn bin(name: &str) -> PathBuf {
    let exe = std::env::current_exe().expect("test executable path");
    let dir = exe
        .parent()
        .and_then(|d| d.parent())
        .expect("target/<profile>/deps");
    let path = dir.join(name);
    assert!(
        path.exists(),
        "{} not built: run `cargo build --release --workspace --bins` first (launch/test does)",
        path.display()
    );
    path
}

pub fn command(name: &str) -> Command {
    Command::new(bin(name))
}

/// Starts pushq binary `name` with `args` in `domain`, logging at info to the file `log`
/// (stderr; stdin and stdout closed).
pub fn spawn_in_domain(name: &str, domain: &str, args: &[&str], log: &std::path::Path) -> Child {
    let out = std::fs::File::create(log).expect("create log file");
    command(name)
        .args(args)
        .env("PUSHQ_DOMAIN", domain)
        .env("RUST_LOG", "info")
        .stdin(std::process::Stdio::null())
        .stdout(std::process::Stdio::null())
        .stderr(out)
        .spawn()
        .unwrap_or_else(|e| panic!("start {name}: {e}"))
}

/// Starts `pushq-supervisor` on launch file `file`, its stdout and stderr (info level)
/// to the file `log`, stdin closed.
pub fn spawn_supervisor(file: &std::path::Path, log: &std::path::Path) -> Child {
    let out = std::fs::File::create(log).expect("create log file");
    command("pushq-supervisor")
        .arg(file)
        .env("RUST_LOG", "info")
        .stdout(out.try_clone().expect("clone log file"))
        .stderr(out)
        .stdin(std::process::Stdio::null())
        .spawn()
        .expect("start pushq-supervisor")
}

/// A `pushq-supervisor` a test started for one domain (with [`spawn_supervisor`] or in a
/// network namespace), its output in a log file. Dropping it kills the supervisor (a failed
/// assertion included); [`Supervised::stop`] stops it as a user does and checks it left
/// nothing behind.
pub struct Supervised {
    domain: String,
    child: Child,
    log: PathBuf,
}

impl Supervised {
    /// `child` is the supervisor of `domain`, writing to the file `log`.
    pub fn new(child: Child, domain: &str, log: PathBuf) -> Supervised {
        Supervised {
            domain: domain.to_string(),
            child,
            log,
        }
    }

    pub fn name(&self) -> &str {
        &self.domain
    }

    pub fn domain(&self) -> pushq_messages::Domain {
        pushq_messages::Domain::from_name(&self.domain).expect("a valid domain name")
    }

    /// The log so far.
    pub fn log(&self) -> String {
        std::fs::read_to_string(&self.log).unwrap_or_default()
    }

    /// Whether the supervisor still runs.
    pub fn running(&mut self) -> bool {
        self.child.try_wait().expect("try_wait").is_none()
    }

    /// Waits for the supervisor to exit by itself, failing the test after `limit`.
    pub fn wait(&mut self, limit: Duration) -> std::process::ExitStatus {
        wait_with_limit(&mut self.child, limit)
    }

    /// Sends `sig` (SIGINT as Ctrl-C, SIGTERM) and asserts a clean exit within 20 s, no
    /// process of the domain left and no iceoryx2 file of it.
    pub fn stop(mut self, sig: libc::c_int) {
        signal(&self.child, sig);
        let status = wait_with_limit(&mut self.child, Duration::from_secs(20));
        assert!(
            status.success(),
            "supervisor exit {status}; log:\n{}",
            self.log()
        );
        assert!(
            eventually(Duration::from_secs(2), || pids_in_domain(&self.domain)
                .is_empty()),
            "processes left: {:?}",
            pids_in_domain(&self.domain)
        );
        let left = self.domain().leftovers();
        assert!(left.is_empty(), "iceoryx2 files left: {left:?}");
    }
}

impl Drop for Supervised {
    fn drop(&mut self) {
        if self.child.try_wait().ok().flatten().is_none() {
            let _ = self.child.kill();
            let _ = self.child.wait();
        }
    }
}

/// The venv's Python (target/pyenv, made by launch/deps.sh's `pushq_ensure_python_client`
/// with iceoryx2, rerun-sdk and eclipse-zenoh); `PUSHQ_PYTHON` overrides it.
pub fn python() -> PathBuf {
    if let Some(p) = std::env::var_os("PUSHQ_PYTHON") {
        return p.into();
    }
    let py = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../target/pyenv/bin/python");
    assert!(
        py.exists(),
        "{} missing: run ./launch/test (it creates the venv)",
        py.display()
    );
    py
}

/// One `[[process]]` table of a launch file: pushq binary `program` (its path in this
/// build) with `args`, ready once the services `ready` exist.
pub fn launch_process(name: &str, program: &str, args: &[&str], ready: &[&str]) -> String {
    let q = |v: &[&str]| {
        v.iter()
            .map(|a| format!("{a:?}"))
            .collect::<Vec<_>>()
            .join(", ")
    };
    format!(
        "\n[[process]]\nname = \"{name}\"\nprogram = \"{}\"\nargs = [{}]\nready = [{}]\n",
        bin(program).display(),
        q(args),
        q(ready)
    )
}

/// Runs to completion, returning the output; panics with stderr if it cannot start.
pub fn run(cmd: &mut Command) -> Output {
    cmd.output().expect("start process")
}

pub fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

pub fn stdout(o: &Output) -> String {
    String::from_utf8_lossy(&o.stdout).into_owned()
}

/// Sends a signal (e.g. `libc::SIGINT`) to a child.
pub fn signal(child: &Child, sig: libc::c_int) {
    // SAFETY: kill(2) on our own child's pid.
    let rc = unsafe { libc::kill(child.id() as libc::pid_t, sig) };
    assert_eq!(rc, 0, "kill({}, {sig})", child.id());
}

/// Waits for a child to exit, killing it and failing the test after `limit`.
pub fn wait_with_limit(child: &mut Child, limit: Duration) -> std::process::ExitStatus {
    let start = Instant::now();
    loop {
        if let Some(status) = child.try_wait().expect("try_wait") {
            return status;
        }
        if start.elapsed() > limit {
            let _ = child.kill();
            panic!("process {} still running after {limit:?}", child.id());
        }
        std::thread::sleep(Duration::from_millis(20));
    }
}

/// Polls `cond` every 20 ms until it holds or `limit` passes.
pub fn eventually(limit: Duration, mut cond: impl FnMut() -> bool) -> bool {
    let start = Instant::now();
    while start.elapsed() < limit {
        if cond() {
            return true;
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    cond()
}

/// Pids of the live processes started with `PUSHQ_DOMAIN=<domain>`, with their names.
pub fn pids_in_domain(domain: &str) -> Vec<(u32, String)> {
    let needle = format!("PUSHQ_DOMAIN={domain}");
    let mut found = Vec::new();
    for entry in std::fs::read_dir("/proc").into_iter().flatten().flatten() {
        let Some(pid) = entry
            .file_name()
            .to_str()
            .and_then(|s| s.parse::<u32>().ok())
        else {
            continue;
        };
        let Ok(env) = std::fs::read(entry.path().join("environ")) else {
            continue;
        };
        if !env.split(|&b| b == 0).any(|kv| kv == needle.as_bytes()) {
            continue;
        }
        let stat = std::fs::read_to_string(entry.path().join("stat")).unwrap_or_default();
        // A zombie has exited; only its parent's wait is missing.
        let zombie = stat
            .rsplit(") ")
            .next()
            .is_some_and(|rest| rest.starts_with('Z'));
        if !zombie {
            let name = std::fs::read_to_string(entry.path().join("comm")).unwrap_or_default();
            found.push((pid, name.trim().to_string()));
        }
    }
    found
}

/// A domain name no other test or pipeline uses.
pub fn unique_domain(tag: &str) -> String {
    use std::sync::atomic::{AtomicU32, Ordering};
    static N: AtomicU32 = AtomicU32::new(0);
    format!(
        "e2e-{tag}-{}-{}",
        std::process::id(),
        N.fetch_add(1, Ordering::SeqCst)
    )
}

/// Processes a test started in `domain`, stopped the way the supervisor stops them:
/// SIGTERM, a grace period, SIGKILL only for one that hangs; then what dead nodes left
/// is removed with the supervisor's own mechanism ([`pushq_launch::finish_domain`]), the
/// domain's marker included. Dropping it stops them too (a failed assertion included).
pub struct DomainProcesses {
    domain: String,
    children: Vec<Child>,
}

impl DomainProcesses {
    pub fn new(domain: &str) -> DomainProcesses {
        DomainProcesses {
            domain: domain.to_string(),
            children: Vec::new(),
        }
    }

    pub fn push(&mut self, child: Child) {
        self.children.push(child);
    }

    /// Stops every process and returns the domain's files that are still left.
    pub fn stop(mut self) -> Vec<PathBuf> {
        self.stop_all()
    }

    fn stop_all(&mut self) -> Vec<PathBuf> {
        for c in &self.children {
            // SAFETY: kill(2) on our own child's pid (not yet waited for).
            unsafe { libc::kill(c.id() as libc::pid_t, libc::SIGTERM) };
        }
        for c in &mut self.children {
            let start = Instant::now();
            while c.try_wait().ok().flatten().is_none() {
                if start.elapsed() > Duration::from_secs(5) {
                    let _ = c.kill();
                    let _ = c.wait();
                    break;
                }
                std::thread::sleep(Duration::from_millis(10));
            }
        }
        self.children.clear();
        match pushq_messages::Domain::from_name(&self.domain) {
            Ok(d) => pushq_launch::finish_domain(&d, true),
            Err(_) => Vec::new(),
        }
    }
}

impl Drop for DomainProcesses {
    fn drop(&mut self) {
        if !self.children.is_empty() {
            self.stop_all();
        }
    }
}
