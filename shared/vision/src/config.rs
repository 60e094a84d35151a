//! Tracker settings: object sizes (from the world), grey-level thresholds, blob size limits and
//! the identity-linking limits; loadable from a `[tracker]` TOML table.

use pushq_world::{Millimetres, WorldConfig};
use serde::Deserialize;

/// How the tracker tells objects apart and follows them.
#[derive(Clone, Copy, Debug, PartialEq, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct TrackerConfig {
    pub tool_radius: Millimetres,
    pub ball_radius: Millimetres,
    /// Pixels at or below this grey level are tool candidates (the tool is dark).
    pub tool_threshold: u8,
    /// Pixels at or above this grey level are ball candidates (balls are light).
    pub ball_threshold: u8,
    /// Blobs smaller than this fraction of one object's area are noise. Below ½ so that a ball
    /// half outside the image is still seen.
    pub min_area_fraction: f64,
    /// A light blob larger than this many ball areas is taken for touching balls (merged).
    pub merged_area_fraction: f64,
    /// Largest distance a ball may move between two frames and keep its identity.
    pub max_jump: Millimetres,
    /// Detection looks at every n-th row (1: all); measurement always uses them all.
    pub detect_step: usize,
    /// Frames an unseen ball keeps its identity (e.g. while merged with a neighbour), unless it
    /// was last seen at the image border, in which case it left the view and is dropped at once.
    pub keep_lost_frames: u32,
}

impl TrackerConfig {
    /// Sizes from `world`; thresholds halfway between the sim renderer's default grey levels
    /// (background 150, tool 40, balls 230); identities kept over jumps up to one ball diameter,
    /// about 2.5 world steps, so that a ball never takes over a touching neighbour's identity.
    pub fn for_world(world: &WorldConfig) -> TrackerConfig {
        TrackerConfig {
            tool_radius: Millimetres(world.tool_radius()),
            ball_radius: Millimetres(world.ball_radius()),
            tool_threshold: 95,
            ball_threshold: 190,
            min_area_fraction: 0.2,
            merged_area_fraction: 1.4,
            max_jump: world.ball_diameter,
            detect_step: 2,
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
        let c: TrackerConfig = toml::from_str("ball_threshold = 200\nmax_jump = 2.5\n").unwrap();
        assert_eq!(c.ball_threshold, 200);
        assert_eq!(c.max_jump, Millimetres(2.5));
        assert_eq!(c.tool_threshold, TrackerConfig::default().tool_threshold);
        assert!(toml::from_str::<TrackerConfig>("ball_treshold = 200\n").is_err());
    }
}
