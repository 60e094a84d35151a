//! Helpers to run the supervisor binary on a launch file and watch its output and children.

#![allow(dead_code)]

use std::cell::RefCell;
use std::io::{BufRead, BufReader, Read};
use std::os::unix::process::ExitStatusExt;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus, Stdio};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

pub const SUPERVISOR: &str = env!("CARGO_BIN_EXE_pushq-supervisor");

pub fn write_launch(dir: &Path, name: &str, text: &str) -> PathBuf {
    let path = dir.join(name);
    std::fs::write(&path, text).unwrap();
    path
}

/// A TOML basic string (the scripts here are ASCII).
pub fn toml_str(s: &str) -> String {
    format!("\"{}\"", s.replace('\\', "\\\\").replace('"', "\\\""))
}

/// A `[[process]]` table running `sh -c script`, plus `extra` TOML lines.
pub fn sh_process(name: &str, script: &str, extra: &str) -> String {
    format!(
        "[[process]]\nname = \"{name}\"\nprogram = \"sh\"\nargs = [\"-c\", {}]\n{extra}",
        toml_str(script)
    )
}

/// Alive = exists and is not a zombie (a container's init may not reap orphans).
pub fn alive(pid: u32) -> bool {
    match std::fs::read_to_string(format!("/proc/{pid}/stat")) {
        Ok(stat) => stat
            .rsplit_once(')')
            .is_some_and(|(_, rest)| !rest.trim_start().starts_with(['Z', 'X'])),
        Err(_) => false,
    }
}

pub fn killed_by(status: &ExitStatus) -> Option<i32> {
    status.signal()
}

/// Polls `cond` until it holds; panics after a generous bound instead of hanging.
pub fn until(what: &str, mut cond: impl FnMut() -> bool) {
    let give_up = Instant::now() + Duration::from_secs(60);
    while !cond() {
        assert!(Instant::now() < give_up, "gave up waiting for {what}");
        std::thread::sleep(Duration::from_millis(5));
    }
}

/// A running supervisor with its stdout and stderr collected.
pub struct Supervisor {
    child: RefCell<Child>,
    out: Arc<Mutex<String>>,
    err: Arc<Mutex<String>>,
    readers: RefCell<Vec<JoinHandle<()>>>,
}

fn collect(pipe: impl Read + Send + 'static, into: Arc<Mutex<String>>) -> JoinHandle<()> {
    std::thread::spawn(move || {
        for line in BufReader::new(pipe).lines() {
            let Ok(line) = line else { break };
            let mut text = into.lock().unwrap();
            text.push_str(&line);
            text.push('\n');
        }
    })
}

impl Supervisor {
    pub fn start(launch: &Path) -> Supervisor {
        Self::start_with(launch, &[])
    }

    pub fn start_with(launch: &Path, env: &[(&str, &str)]) -> Supervisor {
        let mut cmd = Command::new(SUPERVISOR);
        cmd.arg(launch).envs(env.iter().copied());
        Self::start_command(cmd)
    }

    /// Runs `cmd` (the supervisor, or a wrapper that execs it) with its output collected.
    pub fn start_command(mut cmd: Command) -> Supervisor {
        let mut child = cmd
            .env("RUST_LOG", "info")
            .stdin(Stdio::null())
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap();
        let out = Arc::<Mutex<String>>::default();
        let err = Arc::<Mutex<String>>::default();
        let readers = vec![
            collect(child.stdout.take().unwrap(), out.clone()),
            collect(child.stderr.take().unwrap(), err.clone()),
        ];
        Supervisor {
            child: RefCell::new(child),
            out,
            err,
            readers: RefCell::new(readers),
        }
    }

    pub fn pid(&self) -> u32 {
        self.child.borrow().id()
    }

    pub fn stdout(&self) -> String {
        self.out.lock().unwrap().clone()
    }

    pub fn stderr(&self) -> String {
        self.err.lock().unwrap().clone()
    }

    pub fn wait_for_out(&self, text: &str) {
        until(&format!("stdout {text:?}"), || self.stdout().contains(text));
    }

    pub fn wait_for_err(&self, text: &str) {
        until(&format!("stderr {text:?}\n{}", self.stderr()), || {
            self.stderr().contains(text)
        });
    }

    /// Pid of the latest start of `name`, from `[supervisor] started NAME (pid N)`.
    pub fn child_pid(&self, name: &str) -> u32 {
        let needle = format!("[supervisor] started {name} (pid ");
        self.wait_for_err(&needle);
        let err = self.stderr();
        let at = err.rfind(&needle).unwrap() + needle.len();
        err[at..].split(')').next().unwrap().parse().unwrap()
    }

    /// Pid of the start of `name` whose line ends with `suffix`.
    pub fn child_pid_after(&self, name: &str, suffix: &str) -> u32 {
        let needle = format!("[supervisor] started {name} (pid ");
        let mut pid = 0;
        until(&format!("a start of {name} {suffix}"), || {
            let err = self.stderr();
            for line in err
                .lines()
                .filter(|l| l.contains(&needle) && l.ends_with(suffix))
            {
                let at = line.find(&needle).unwrap() + needle.len();
                pid = line[at..].split(')').next().unwrap().parse().unwrap();
            }
            pid != 0
        });
        pid
    }

    pub fn signal(&self, signal: i32) {
        unsafe { libc::kill(self.pid() as i32, signal) };
    }

    /// Sends `signal` and waits for the supervisor to exit.
    pub fn terminate(&self, signal: i32) -> ExitStatus {
        self.signal(signal);
        self.wait()
    }

    /// Waits for the exit and for the last output lines.
    pub fn wait(&self) -> ExitStatus {
        let mut status = None;
        until(
            &format!("the supervisor to exit\n{}", self.stderr()),
            || {
                status = self.child.borrow_mut().try_wait().unwrap();
                status.is_some()
            },
        );
        for reader in self.readers.borrow_mut().drain(..) {
            reader.join().unwrap();
        }
        status.unwrap()
    }
}

impl Drop for Supervisor {
    fn drop(&mut self) {
        let mut child = self.child.borrow_mut();
        if child.try_wait().ok().flatten().is_none() {
            let _ = child.kill();
            let _ = child.wait();
        }
    }
}
