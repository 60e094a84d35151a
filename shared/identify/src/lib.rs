//! World identification: reads a `pushq-record` recording (tracked tool and balls per
//! frame, the motor reports of the commands with their stamps) and fits the world's
//! parameters to it, `[world.rig]` included, each with its uncertainty, as a `[world]`
//! config that `pushq-learner train --config` loads.

mod balls;
mod fit;
mod motion;
mod nelder_mead;
mod recording;

pub use fit::{Estimate, FitOptions, Identified, StepEvent, identify, steps_of};
pub use motion::StageProfile;
pub use recording::{Command, Frame, Recording, RecordingError};
