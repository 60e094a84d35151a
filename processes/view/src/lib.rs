//! `pushq-view`: a passive subscriber of a pipeline's services that logs what it sees to
//! Rerun (an `.rrd` file, a native viewer or the web viewer). The subscribing loop only
//! copies and queues; a logging thread talks to Rerun and whatever it cannot keep up with
//! is dropped and counted, so the view never slows the loop down.

mod collect;
pub mod layout;
mod log;
pub mod viewer;

use std::path::PathBuf;
use std::time::Duration;

pub use collect::{ViewSummary, run};

/// What [`run`] logs and how often.
#[derive(Clone, Debug)]
pub struct ViewOptions {
    /// Frames logged per second at most (their image, state, truth and motor report);
    /// a camera-paced loop (25 frames/s) is logged whole.
    pub max_rate: f64,
    /// Log the image of every k-th logged frame (1 = every one).
    pub image_every: u64,
    /// Shrink each logged image by this integer factor (1 = full size).
    pub downscale: u32,
    /// Tool positions kept in the trail.
    pub trail: usize,
    /// Events waiting for the logging thread before new ones are dropped (and counted).
    pub queue: usize,
    /// Learner folder whose table (`q.npy` + `meta.toml`) is drawn as the policy; `None`
    /// draws none.
    pub table: Option<PathBuf>,
    /// How often the table is checked for a new checkpoint.
    pub policy_every: Duration,
    /// Relative cells drawn around the tool in the greedy field: `-r..=r` on both axes.
    pub policy_radius: i32,
    /// Length of the action arrow on the camera image, in image pixels.
    pub arrow_px: f32,
    /// Stop after this long (`None` = until SIGINT / SIGTERM).
    pub duration: Option<Duration>,
}

impl Default for ViewOptions {
    fn default() -> Self {
        ViewOptions {
            max_rate: 60.0,
            image_every: 1,
            downscale: 2,
            trail: 50,
            queue: 64,
            table: None,
            policy_every: Duration::from_secs(5),
            policy_radius: 12,
            arrow_px: 60.0,
            duration: None,
        }
    }
}

/// Why the view stopped early.
#[derive(Debug, thiserror::Error)]
pub enum ViewError {
    #[error(transparent)]
    Domain(#[from] pushq_messages::DomainError),
    #[error(transparent)]
    Messages(#[from] pushq_messages::MessagesError),
    #[error("rerun: {0}")]
    Rerun(String),
    #[error("logging thread: {0}")]
    Logger(String),
}
