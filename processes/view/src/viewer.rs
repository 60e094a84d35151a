//! The Rerun viewer process `pushq-view` starts for `--connect` and `--web`: bound to
//! loopback unless asked otherwise, in a process group of its own, and ended with
//! `pushq-view`, on its return (drop) and, if `pushq-view` is killed, by a parent-death signal.

use std::io;
use std::net::{IpAddr, Ipv4Addr, SocketAddr, TcpStream};
use std::os::unix::process::CommandExt as _;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

/// Where a started viewer listens unless `--bind` says otherwise.
pub const LOOPBACK: IpAddr = IpAddr::V4(Ipv4Addr::LOCALHOST);

/// Runs the viewer under `sh`, which on SIGTERM (the parent-death signal below) ends its
/// whole process group: the `rerun` of the Python wheel is a launcher that starts the real
/// viewer as its own child, which a signal to the launcher alone would leave running.
const GROUP_GUARD: &str = r#"trap 'trap - TERM; kill 0' TERM INT HUP; "$0" "$@" & wait $!"#;

/// How long the viewer has to exit on SIGTERM before its group is killed.
const GRACE: Duration = Duration::from_secs(3);

/// A running viewer and its process group; dropping it stops them.
#[derive(Debug)]
pub struct Viewer {
    guard: Child,
    /// The group's id: the guard's pid (it leads the group).
    pgid: libc::pid_t,
}

impl Viewer {
    /// Starts `program args` in its own process group with a parent-death signal.
    /// `program` is looked up first (PATH for a bare name): the shell in between would
    /// otherwise turn a missing viewer into a line on stderr and a run without one.
    pub fn spawn(program: &Path, args: &[String]) -> io::Result<Viewer> {
        let program = resolve(program)?;
        // SAFETY: getpid has no preconditions.
        let parent = unsafe { libc::getpid() };
        let mut cmd = Command::new("/bin/sh");
        cmd.arg("-c")
            .arg(GROUP_GUARD)
            .arg(&program)
            .args(args)
            .stdin(Stdio::null())
            // Ctrl-C in the terminal reaches pushq-view's group only; pushq-view then ends this one.
            .process_group(0);
        // SAFETY: between fork and exec only async-signal-safe calls (prctl, getppid, _exit).
        unsafe {
            cmd.pre_exec(move || {
                if libc::prctl(libc::PR_SET_PDEATHSIG, libc::SIGTERM) != 0 {
                    return Err(io::Error::last_os_error());
                }
                // The parent may have died before the prctl: then no signal would come.
                if libc::getppid() != parent {
                    libc::_exit(1);
                }
                Ok(())
            });
        }
        let guard = cmd.spawn()?;
        let pgid = guard.id() as libc::pid_t;
        Ok(Viewer { guard, pgid })
    }

    /// The process group's id (the group leader's pid).
    pub fn pgid(&self) -> u32 {
        self.pgid as u32
    }

    /// Whether any process of the group is still alive (the guard reaped if it exited).
    fn alive(&mut self) -> bool {
        let _ = self.guard.try_wait();
        // SAFETY: kill(2) with signal 0 only checks the group for existence.
        unsafe { libc::killpg(self.pgid, 0) == 0 }
    }
}

impl Drop for Viewer {
    fn drop(&mut self) {
        // SAFETY: kill(2) on the process group this struct started.
        unsafe { libc::killpg(self.pgid, libc::SIGTERM) };
        let start = Instant::now();
        while self.alive() {
            if start.elapsed() > GRACE {
                tracing::warn!(
                    pgid = self.pgid,
                    "viewer still running {GRACE:?} after SIGTERM: killed"
                );
                // SAFETY: as above.
                unsafe { libc::killpg(self.pgid, libc::SIGKILL) };
                let _ = self.guard.wait();
                break;
            }
            std::thread::sleep(Duration::from_millis(20));
        }
    }
}

/// `program` as a path to an executable file: as given when it has a `/`, else from PATH.
fn resolve(program: &Path) -> io::Result<PathBuf> {
    use std::os::unix::fs::PermissionsExt as _;
    let executable = |p: &Path| {
        std::fs::metadata(p).is_ok_and(|m| m.is_file() && m.permissions().mode() & 0o111 != 0)
    };
    if program.components().count() > 1 {
        return if executable(program) {
            Ok(program.to_path_buf())
        } else {
            Err(io::Error::new(
                io::ErrorKind::NotFound,
                "no such executable file",
            ))
        };
    }
    std::env::var_os("PATH")
        .iter()
        .flat_map(std::env::split_paths)
        .map(|dir| dir.join(program))
        .find(|p| executable(p))
        .ok_or_else(|| {
            io::Error::new(
                io::ErrorKind::NotFound,
                "not found in PATH (pip install rerun-sdk==0.36.3, or give --viewer PATH)",
            )
        })
}

/// Whether something already listens on `port` of this machine (then no viewer is started:
/// `--connect` sends to it).
pub fn listening(port: u16) -> bool {
    TcpStream::connect_timeout(&SocketAddr::new(LOOPBACK, port), Duration::from_secs(1)).is_ok()
}

/// Arguments of a viewer serving the web viewer on `http_port` and its gRPC proxy on
/// `grpc_port`, both on `bind`.
pub fn web_args(http_port: u16, grpc_port: u16, bind: IpAddr) -> Vec<String> {
    vec![
        "--serve-web".into(),
        format!("--web-viewer-port={http_port}"),
        format!("--port={grpc_port}"),
        format!("--bind={bind}"),
    ]
}

/// Arguments of a native viewer listening for SDKs on `port` of `bind` (what
/// `rerun::spawn` passes, with the bind address it leaves at 0.0.0.0).
pub fn native_args(port: u16, bind: IpAddr) -> Vec<String> {
    vec![
        format!("--port={port}"),
        format!("--bind={bind}"),
        "--memory-limit=75%".into(),
        "--server-memory-limit=1GiB".into(),
        "--expect-data-soon".into(),
    ]
}
