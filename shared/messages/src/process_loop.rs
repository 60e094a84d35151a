//! The one loop every pushq process runs: a WaitSet that sleeps until its attachments
//! wake it and doubles as the shutdown signal. It ends only on SIGINT / SIGTERM or when
//! the process's own step says so; a wait broken by anything else is resumed.

use core::time::Duration;

use iceoryx2::prelude::*;
use iceoryx2::waitset::{WaitSetAttachmentId, WaitSetRunResult};

use crate::MessagesError;

/// Why [`run`] returned (a step's failure is its `Err`).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum LoopEnd {
    /// SIGINT or SIGTERM (iceoryx2 does not say which).
    Signal,
    /// A step returned `Ok(false)`: the process's own stop condition.
    Stopped,
}

/// A WaitSet for the current thread whose [`run`] returns on SIGINT / SIGTERM.
pub fn waitset() -> Result<WaitSet<ipc::Service>, MessagesError> {
    WaitSetBuilder::new()
        .signal_handling_mode(SignalHandlingMode::HandleTerminationRequests)
        .create::<ipc::Service>()
        .map_err(|e| MessagesError::WaitSet(format!("create: {e:?}")))
}

/// iceoryx2 installs its SIGINT/SIGTERM handlers on a WaitSet's first wait: one wait
/// without blocking, before a process starts publishing, makes a signal sent right after
/// start end its loop cleanly instead of killing it. Events seen here stay pending.
pub fn signal_pending(ws: &WaitSet<ipc::Service>) -> bool {
    ws.wait_and_process_once_with_timeout(|_| CallbackProgression::Continue, Duration::ZERO)
        .is_ok_and(|r| r == WaitSetRunResult::TerminationRequest)
}

/// Runs `ws`, calling `step` for every attachment that woke it, until SIGINT / SIGTERM
/// (`Ok(LoopEnd::Signal)`), a step returns `Ok(false)` (`Ok(LoopEnd::Stopped)`) or fails
/// (the first error).
///
/// iceoryx2 reports `Interrupt` whenever the blocking wait returns `EINTR`. Linux does
/// that for SIGINT and SIGTERM, but also when a stopped process is continued (SIGSTOP or
/// Ctrl-Z, then SIGCONT or `fg`; a debugger attaching), with no signal to handle. So an
/// `Interrupt` is never an end by itself: the wait is resumed, and iceoryx2 checks its
/// termination flag first thing, which a real SIGINT / SIGTERM has set.
pub fn run<E>(
    ws: &WaitSet<ipc::Service>,
    mut step: impl FnMut(WaitSetAttachmentId<ipc::Service>) -> Result<bool, E>,
) -> Result<LoopEnd, E>
where
    E: From<MessagesError>,
{
    let mut failure = None;
    loop {
        let result = ws.wait_and_process(|id| match step(id) {
            Ok(true) => CallbackProgression::Continue,
            Ok(false) => CallbackProgression::Stop,
            Err(e) => {
                failure = Some(e);
                CallbackProgression::Stop
            }
        });
        if let Some(e) = failure {
            return Err(e);
        }
        match result {
            Ok(WaitSetRunResult::TerminationRequest) => return Ok(LoopEnd::Signal),
            Ok(WaitSetRunResult::StopRequest) => return Ok(LoopEnd::Stopped),
            Ok(WaitSetRunResult::Interrupt | WaitSetRunResult::AllEventsHandled) => {}
            Err(e) => return Err(MessagesError::WaitSet(format!("wait: {e:?}")).into()),
        }
    }
}
