//! Signals as a wake-up source for the supervisor's one loop: SIGINT, SIGTERM, SIGHUP,
//! SIGCHLD, SIGTSTP and SIGCONT are blocked and read from a `signalfd`, polled together
//! with other descriptors, so one call sleeps until a deadline, a message, a child's exit,
//! a termination request or Ctrl-Z, whatever signal handlers other libraries install.

use std::cell::Cell;
use std::fmt;
use std::io;
use std::os::fd::{AsRawFd, FromRawFd, OwnedFd, RawFd};
use std::time::{Duration, Instant};

/// A second termination signal of the same kind within this time is the same request
/// delivered twice (GNU `timeout` signals its child and then its whole process group; a
/// terminal's Ctrl-C may reach a wrapper script and the supervisor): not a second Ctrl-C.
pub const SAME_REQUEST: Duration = Duration::from_millis(200);

/// The signals the supervisor reads from its `signalfd`.
const BLOCKED: [libc::c_int; 6] = [
    libc::SIGINT,
    libc::SIGTERM,
    libc::SIGHUP,
    libc::SIGCHLD,
    libc::SIGTSTP,
    libc::SIGCONT,
];

/// A request to stop the pipeline.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Termination {
    Interrupt,
    Terminate,
    HangUp,
}

impl fmt::Display for Termination {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            Termination::Interrupt => "SIGINT",
            Termination::Terminate => "SIGTERM",
            Termination::HangUp => "SIGHUP",
        })
    }
}

/// Why [`SignalWaiter::wait`] returned.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Wake {
    Termination(Termination),
    /// Some child changed state: poll the children.
    ChildExited,
    /// One of the extra descriptors became readable.
    Readable,
    /// SIGTSTP (Ctrl-Z): pause the pipeline and stop.
    Suspend,
    /// SIGCONT: the supervisor was continued; its children are to be too.
    Continued,
    Timeout,
}

/// Owns the blocked signal set of the calling thread and a `signalfd` that reads it.
///
/// Block the signals on the main thread before any other thread starts, so that every thread
/// inherits the mask and the signals wait in the queue for [`SignalWaiter::wait`]. Children get
/// an empty mask again (see `child.rs`). In a thread of a multi-threaded test harness only that
/// thread blocks them: process-directed signals then go elsewhere and `wait` just times out.
pub struct SignalWaiter {
    fd: OwnedFd,
    /// The last termination request and when it came, to tell a duplicate from a second one.
    last_request: Cell<Option<(Termination, Instant)>>,
}

impl SignalWaiter {
    /// Blocks SIGINT, SIGTERM, SIGHUP, SIGCHLD, SIGTSTP and SIGCONT in the calling thread.
    pub fn block_in_this_thread() -> io::Result<SignalWaiter> {
        let set = signal_set(&BLOCKED);
        // SAFETY: a valid signal set; the descriptor returned by signalfd is owned from
        // here on.
        unsafe {
            let rc = libc::pthread_sigmask(libc::SIG_BLOCK, &set, std::ptr::null_mut());
            if rc != 0 {
                return Err(io::Error::from_raw_os_error(rc));
            }
            let fd = libc::signalfd(-1, &set, libc::SFD_NONBLOCK | libc::SFD_CLOEXEC);
            if fd < 0 {
                return Err(io::Error::last_os_error());
            }
            Ok(SignalWaiter {
                fd: OwnedFd::from_raw_fd(fd),
                last_request: Cell::new(None),
            })
        }
    }

    /// Stops the whole process the way a terminal's Ctrl-Z does (SIGTSTP, default action)
    /// and returns once it is continued, with the time it stood still. In an orphaned
    /// process group, where no shell could continue it, the kernel ignores the stop and
    /// this returns at once. Call it from the thread that blocked the signals.
    pub fn stop_this_process(&self) -> Duration {
        let set = signal_set(&[libc::SIGTSTP]);
        let start = Instant::now();
        // SAFETY: plain syscalls on this thread's own signal state. SIGTSTP is unblocked
        // only around raise, which delivers it to this thread before it returns.
        unsafe {
            libc::signal(libc::SIGTSTP, libc::SIG_DFL);
            libc::pthread_sigmask(libc::SIG_UNBLOCK, &set, std::ptr::null_mut());
            libc::raise(libc::SIGTSTP);
            libc::pthread_sigmask(libc::SIG_BLOCK, &set, std::ptr::null_mut());
        }
        start.elapsed()
    }

    /// Sleeps until one of the blocked signals arrives or `timeout` passes.
    pub fn wait(&self, timeout: Duration) -> Wake {
        self.wait_or_readable(&[], timeout)
    }

    /// Like [`SignalWaiter::wait`], and also returns [`Wake::Readable`] when one of `fds`
    /// (e.g. iceoryx2 listeners) becomes readable. Signals are reported first.
    pub fn wait_or_readable(&self, fds: &[RawFd], timeout: Duration) -> Wake {
        if let Some(wake) = self.read_signal() {
            return wake;
        }
        let mut polled: Vec<libc::pollfd> = std::iter::once(self.fd.as_raw_fd())
            .chain(fds.iter().copied())
            .map(|fd| libc::pollfd {
                fd,
                events: libc::POLLIN,
                revents: 0,
            })
            .collect();
        // Round up so that a sub-millisecond remainder does not become a busy loop.
        let ms = timeout.as_micros().div_ceil(1000).min(i32::MAX as u128) as libc::c_int;
        // SAFETY: valid pollfd array of the given length.
        let n = unsafe { libc::poll(polled.as_mut_ptr(), polled.len() as libc::nfds_t, ms) };
        if n <= 0 {
            // Timeout, or EINTR from a signal not in the set: the caller polls and waits again.
            return Wake::Timeout;
        }
        if let Some(wake) = self.read_signal() {
            return wake;
        }
        if polled[1..].iter().any(|p| p.revents != 0) {
            Wake::Readable
        } else {
            Wake::Timeout
        }
    }

    /// The next signal read, a duplicate termination request skipped.
    fn read_signal(&self) -> Option<Wake> {
        loop {
            let request = match self.read_signo()? {
                libc::SIGINT => Termination::Interrupt,
                libc::SIGTERM => Termination::Terminate,
                libc::SIGHUP => Termination::HangUp,
                libc::SIGTSTP => return Some(Wake::Suspend),
                libc::SIGCONT => return Some(Wake::Continued),
                _ => return Some(Wake::ChildExited),
            };
            let now = Instant::now();
            let duplicate = self
                .last_request
                .get()
                .is_some_and(|(last, at)| last == request && now - at < SAME_REQUEST);
            if duplicate {
                tracing::info!(
                    "{request} again within {} ms: the same request, not a second one",
                    SAME_REQUEST.as_millis()
                );
                continue;
            }
            self.last_request.set(Some((request, now)));
            return Some(Wake::Termination(request));
        }
    }

    fn read_signo(&self) -> Option<libc::c_int> {
        // SAFETY: signalfd_siginfo is plain data; read writes at most its size.
        unsafe {
            let mut info: libc::signalfd_siginfo = std::mem::zeroed();
            let size = std::mem::size_of::<libc::signalfd_siginfo>();
            let n = libc::read(
                self.fd.as_raw_fd(),
                (&mut info as *mut libc::signalfd_siginfo).cast(),
                size,
            );
            (n == size as isize).then_some(info.ssi_signo as libc::c_int)
        }
    }
}

fn signal_set(signals: &[libc::c_int]) -> libc::sigset_t {
    // SAFETY: sigset_t is plain data, initialised by sigemptyset before use.
    unsafe {
        let mut set: libc::sigset_t = std::mem::zeroed();
        libc::sigemptyset(&mut set);
        for &sig in signals {
            libc::sigaddset(&mut set, sig);
        }
        set
    }
}
