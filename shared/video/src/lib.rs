//! Frames from outside the sim: OpenCV `VideoCapture` sources (camera, video file, image
//! sequence, GStreamer) published on `pushq/frames` like the sim's, and lossless recordings
//! of a running pipeline (PNG sequence or FFV1 .avi plus a CSV of truth and tracked positions).

pub mod capture;
pub mod compare;
pub mod encode;
pub mod record;
mod sidecar;
mod source;

pub use sidecar::SeqMap;
pub use source::{Grabbed, SourceError, SourceSpec, VideoSource};

/// A recording's sidecar CSV, next to its images or video (see [`record::CSV_HEADER`]).
pub const FRAMES_CSV: &str = "frames.csv";
/// A recording's motor reports, one row per report of a command (see [`record::COMMANDS_HEADER`]).
pub const COMMANDS_CSV: &str = "commands.csv";
/// A recording's frame capture stamps (see [`record::FRAME_STAMPS_HEADER`]).
pub const FRAME_STAMPS_CSV: &str = "frame_stamps.csv";
/// A recording's learning stats (see [`record::STATS_HEADER`]).
pub const STATS_CSV: &str = "stats.csv";
