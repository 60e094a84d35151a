//! World identification: reads a `pushq-record` recording (tracked tool per frame, the
//! motor reports of the commands) and fits the world's parameters to it, each with a
//! bootstrap uncertainty, as a `[world]` config that `pushq-learner train --config` loads.

mod fit;
mod recording;

pub use fit::{Estimate, FitOptions, Identified, StepEvent, identify, steps_of};
pub use recording::{Command, Frame, Recording, RecordingError};
