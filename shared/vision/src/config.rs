//! Tracker settings: object sizes (from the world), detection contrasts relative to the
//! background (no grey levels), blob size limits and the identity-linking limits; loadable from
//! a `[tracker]` TOML table. Pixel sizes follow from these and the camera calibration.

use pushq_world::{Millimetres, WorldConfig};
use serde::Deserialize;

/// How the tracker tells objects apart and follows them.
#[derive(Clone, Copy, Debug, PartialEq, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct TrackerConfig {
    pub tool_radius: Millimetres,
    pub ball_radius: Millimetres,
    /// A pixel darker than the background by at least this fraction of it may be the tool's.
    pub tool_contrast: f64,
    /// A pixel lighter than the background by at least this fraction of it may be a ball's.
    pub ball_contrast: f64,
    /// Detection thresholds are also at least this many standard deviations of the frame's
    /// background noise (measured in every frame), so that noise never makes blobs.
    pub noise_sigmas: f64,
    /// Defocus blur expected (Gaussian σ, pixels): widens the measurement windows so a blurred
    /// rim is measured whole, and is the blur of the edge model lone balls are fitted with (a
    /// wrong value costs a little precision, not bias: the model stays symmetric).
    pub blur_px: f64,
    /// Blobs smaller than this fraction of one object's area are noise. Below ½ so that a ball
    /// half outside the image is still seen.
    pub min_area_fraction: f64,
    /// A light blob whose area at half contrast exceeds this many ball areas holds touching
    /// balls (merged).
    pub merged_area_fraction: f64,
    /// Largest distance a ball may move between two frames and keep its identity.
    pub max_jump: Millimetres,
    /// Detection runs on the frame averaged over `n × n` pixels (1: full resolution; 0: the
    /// largest of 1, 2, 4 that keeps a ball at least 4 detection pixels in radius).
    pub detect_scale: usize,
    /// Frames an unseen ball keeps its identity (e.g. while merged with a neighbour), unless it
    /// was last seen at the image border, in which case it left the view and is dropped at once.
    pub keep_lost_frames: u32,
}

impl TrackerConfig {
    /// Sizes from `world`; detection at 15 % (balls) and 25 % (tool) contrast, or 4 noise σ;
    /// identities kept over jumps up to one ball diameter, about 2.5 world steps, so that a
    /// ball never takes over a touching neighbour's identity.
    pub fn for_world(world: &WorldConfig) -> TrackerConfig {
        TrackerConfig {
            tool_radius: Millimetres(world.tool_radius()),
            ball_radius: Millimetres(world.ball_radius()),
            tool_contrast: 0.25,
            ball_contrast: 0.15,
            noise_sigmas: 4.0,
            blur_px: 1.5,
            min_area_fraction: 0.2,
            merged_area_fraction: 1.4,
            max_jump: world.ball_diameter,
            detect_scale: 0,
            keep_lost_frames: 10,
        }
    }
}

impl Default for TrackerConfig {
    fn default() -> TrackerConfig {
        TrackerConfig::for_world(&WorldConfig::default())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn toml_overrides_keep_other_defaults() {
        let c: TrackerConfig = toml::from_str("ball_contrast = 0.3\nmax_jump = 2.5\n").unwrap();
        assert_eq!(c.ball_contrast, 0.3);
        assert_eq!(c.max_jump, Millimetres(2.5));
        assert_eq!(c.tool_contrast, TrackerConfig::default().tool_contrast);
        assert!(toml::from_str::<TrackerConfig>("ball_treshold = 200\n").is_err());
    }
}
