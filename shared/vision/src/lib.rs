//! The pushq tracker: finds the dark tool and the light balls in a Grey8 frame with OpenCV,
//! refines sub-pixel centroids, converts them to plane millimetres and keeps stable ball identities.

mod blob;
mod config;
mod link;
mod result;
mod tracker;

pub use config::TrackerConfig;
pub use result::{BallId, Flags, TrackResult, TrackedBall, TrackedBlob};
pub use tracker::{TrackError, Tracker};
