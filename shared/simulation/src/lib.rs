//! The physical world as a pipeline stage (the library under `pushq-sim`). It steps a `pushq_world::World`,
//! renders each frame straight into shared memory for `pushq/frames`, publishes the
//! ground truth on `pushq/truth`, and plays the motor by applying `pushq/command`.

mod run;
mod sim;
mod stage;

pub use pushq_camera::RenderConfig;
pub use run::{Pace, RunOptions, RunSummary, StopReason, run};
pub use sim::{SimError, SimSettings, Simulator};
pub use stage::{Completion, Event, GrblMotion, Refused, StageModel};
