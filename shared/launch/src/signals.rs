//! Signals as a wake-up source for the supervisor's one loop: SIGINT, SIGTERM, SIGHUP and
//! SIGCHLD are blocked and read from a `signalfd`, polled together with other descriptors,
//! so one call sleeps until a deadline, a message, a child's exit or a termination request,
//! whatever signal handlers other libraries (iceoryx2) install.

use std::fmt;
use std::io;
use std::os::fd::{AsRawFd, FromRawFd, OwnedFd, RawFd};
use std::time::Duration;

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
}

impl SignalWaiter {
    /// Blocks SIGINT, SIGTERM, SIGHUP and SIGCHLD in the calling thread.
    pub fn block_in_this_thread() -> io::Result<SignalWaiter> {
        // SAFETY: sigset_t is plain data, initialised by sigemptyset before use; the
        // descriptor returned by signalfd is owned from here on.
        unsafe {
            let mut set: libc::sigset_t = std::mem::zeroed();
            libc::sigemptyset(&mut set);
            for sig in [libc::SIGINT, libc::SIGTERM, libc::SIGHUP, libc::SIGCHLD] {
                libc::sigaddset(&mut set, sig);
            }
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
            })
        }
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

    fn read_signal(&self) -> Option<Wake> {
        // SAFETY: signalfd_siginfo is plain data; read writes at most its size.
        let signo = unsafe {
            let mut info: libc::signalfd_siginfo = std::mem::zeroed();
            let size = std::mem::size_of::<libc::signalfd_siginfo>();
            let n = libc::read(
                self.fd.as_raw_fd(),
                (&mut info as *mut libc::signalfd_siginfo).cast(),
                size,
            );
            if n != size as isize {
                return None;
            }
            info.ssi_signo as libc::c_int
        };
        Some(match signo {
            libc::SIGINT => Wake::Termination(Termination::Interrupt),
            libc::SIGTERM => Wake::Termination(Termination::Terminate),
            libc::SIGHUP => Wake::Termination(Termination::HangUp),
            _ => Wake::ChildExited,
        })
    }
}
