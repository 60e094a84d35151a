//! The physical world as a pipeline stage (the library under `pushq-sim`). It steps a `pushq_world::World`,
//! renders each frame straight into shared memory for `pushq/frames`, publishes the
//! ground truth on `pushq/truth`, and plays the motor by applying `pushq/command`.

mod latency;
mod run;
mod sim;
mod stage;

pub use latency::{Latency, LatencyError, MAX_LATENCY};
pub use pushq_camera::RenderConfig;
pub use run::{Pace, RunOptions, RunSummary, StopReason, run};
pub use sim::{SimError, SimSettings, Simulator, Snapshot};
pub use stage::{Completion, Event, GrblMotion, Refused, StageModel, StageSetError};
