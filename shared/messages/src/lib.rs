//! Every iceoryx2 service of pushq: message layouts (`#[repr(C)]`, explicit type
//! names), service names and QoS, one domain per pipeline, and typed ports that pair
//! each publisher with a notifier and each subscriber with a listener.
//!
//! A subscriber loop sleeps on a WaitSet and gives up after a deadline:
//!
//! ```no_run
//! use pushq_messages::{Domain, MessagesError, StateReceiver, waitset};
//! # fn main() -> Result<(), Box<dyn std::error::Error>> {
//! let node = Domain::from_env_or("pushq")?.node("pushq-learner")?;
//! let states = StateReceiver::new(&node)?;
//! let ws = waitset()?;
//! let guard = states.attach_deadline(&ws, core::time::Duration::from_secs(1))?;
//! pushq_messages::run(&ws, |id| {
//!     if id.has_event_from(&guard) {
//!         // Consumes the wake-up AND the samples; otherwise the WaitSet spins.
//!         states.drain(|s| println!("frame {} balls {}", s.frame_seq, s.balls().len()))?;
//!     } else if id.has_missed_deadline(&guard) {
//!         eprintln!("no state for 1 s");
//!     }
//!     Ok::<_, MessagesError>(true)
//! })?; // returns on SIGINT / SIGTERM, never on a pause (SIGSTOP, SIGCONT)
//! # Ok(()) }
//! ```

mod clock;
mod command;
mod domain;
mod frame;
mod link;
mod motor;
mod pipeline;
mod process_loop;
mod services;
mod state;
mod stats;
mod timestamps;
mod truth;

pub use clock::monotonic_ns;
pub use command::{InvalidAction, MotorCommand, decode_action, encode_action};
pub use domain::{DOMAIN_ENV, Domain, DomainError, MAX_DOMAIN_LEN, NodeCounts, domains_on_host};
pub use frame::{FrameError, FrameHeader, PixelFormat};
pub use link::LinkStatus;
pub use motor::{MotorOutcome, MotorReport};
pub use pipeline::{NoPipeline, running_domains, wait_for_pipeline};
pub use process_loop::{LoopEnd, run, signal_pending, waitset};
pub use services::*;
pub use state::{MAX_BALLS, TooManyBalls, TrackedBall, TrackedPoint, TrackedState};
pub use stats::LearningStats;
pub use timestamps::Timestamps;
pub use truth::GroundTruth;

/// The iceoryx2 crate this one is built on (pinned `=0.10.0`), for WaitSet types.
pub use iceoryx2;

#[cfg(test)]
mod tests {
    use super::*;
    use iceoryx2::prelude::ZeroCopySend;

    /// Foreign clients and other binaries match on these exact strings.
    #[test]
    fn type_names_are_explicit() {
        // SAFETY: type_name only returns a string; "unsafe" guards the implementation.
        unsafe {
            assert_eq!(
                <Timestamps as ZeroCopySend>::type_name(),
                "pushq::Timestamps"
            );
            assert_eq!(
                <FrameHeader as ZeroCopySend>::type_name(),
                "pushq::FrameHeader"
            );
            assert_eq!(
                <TrackedState as ZeroCopySend>::type_name(),
                "pushq::TrackedState"
            );
            assert_eq!(
                <MotorCommand as ZeroCopySend>::type_name(),
                "pushq::MotorCommand"
            );
            assert_eq!(
                <LearningStats as ZeroCopySend>::type_name(),
                "pushq::LearningStats"
            );
            assert_eq!(
                <MotorReport as ZeroCopySend>::type_name(),
                "pushq::MotorReport"
            );
            assert_eq!(
                <GroundTruth as ZeroCopySend>::type_name(),
                "pushq::GroundTruth"
            );
            assert_eq!(<u8 as ZeroCopySend>::type_name(), "u8");
        }
    }
}
