//! The pushq tracker: finds the dark tool and the light balls in a Grey8 frame with OpenCV,
//! relative to the background illumination (the frame's own, or an empty-slide reference's, so
//! uneven light, vignetting and exposure changes do not matter), measures sub-pixel centres,
//! converts them to plane millimetres and keeps stable ball identities.

mod background;
mod blob;
mod config;
mod fit;
mod link;
mod result;
mod tracker;

pub use background::Reference;
pub use config::TrackerConfig;
pub use result::{BallId, Diagnostics, Flags, TrackResult, TrackedBall, TrackedBlob};
pub use tracker::{TrackError, Tracker};
