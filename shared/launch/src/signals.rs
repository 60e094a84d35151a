//! Signals as a wake-up source for the supervisor's one loop: SIGINT, SIGTERM, SIGHUP and
//! SIGCHLD are blocked and collected with `sigtimedwait`, so one call sleeps until a deadline,
//! a child's exit or a termination request, whatever handlers other libraries install.

use std::fmt;
use std::io;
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
    Timeout,
}

/// Owns the blocked signal set of the calling thread.
///
/// Block the signals on the main thread before any other thread starts, so that every thread
/// inherits the mask and the signals wait in the queue for [`SignalWaiter::wait`]. Children get
/// an empty mask again (see `child.rs`). In a thread of a multi-threaded test harness only that
/// thread blocks them: process-directed signals then go elsewhere and `wait` just times out.
pub struct SignalWaiter {
    set: libc::sigset_t,
}

impl SignalWaiter {
    /// Blocks SIGINT, SIGTERM, SIGHUP and SIGCHLD in the calling thread.
    pub fn block_in_this_thread() -> io::Result<SignalWaiter> {
        // SAFETY: sigset_t is plain data, initialised by sigemptyset before use.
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
            Ok(SignalWaiter { set })
        }
    }

    /// Sleeps until one of the blocked signals arrives or `timeout` passes.
    pub fn wait(&self, timeout: Duration) -> Wake {
        let ts = libc::timespec {
            tv_sec: timeout.as_secs().min(i32::MAX as u64) as libc::time_t,
            tv_nsec: timeout.subsec_nanos() as libc::c_long,
        };
        // SAFETY: valid set and timespec; a null siginfo pointer is allowed.
        let sig = unsafe { libc::sigtimedwait(&self.set, std::ptr::null_mut(), &ts) };
        match sig {
            libc::SIGINT => Wake::Termination(Termination::Interrupt),
            libc::SIGTERM => Wake::Termination(Termination::Terminate),
            libc::SIGHUP => Wake::Termination(Termination::HangUp),
            libc::SIGCHLD => Wake::ChildExited,
            // EAGAIN (timeout) or EINTR (another signal): the caller polls and waits again.
            _ => Wake::Timeout,
        }
    }
}
