//! What "a ball moved towards the right" pays. The paper rewards the controller "when an
//! object is moved towards the right" without saying more; both readings are offered.

use pushq_world::Vector;
use serde::{Deserialize, Serialize};

/// Reward of one ball for one step, from its displacement measured before re-placement
/// (measuring after would pay for pushing balls off the left edge).
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(tag = "rule", rename_all = "kebab-case", deny_unknown_fields)]
pub enum RewardRule {
    /// 1 for any motion with a positive x component (the default: the paper's words).
    #[default]
    Rightward,
    /// 1 for motion within `half_angle_deg` of +x: pays only straight pushes.
    Cone { half_angle_deg: f64 },
}

/// Motion shorter than this is contact jitter, not a push.
const MIN_MOTION_MM: f64 = 1e-9;

impl RewardRule {
    #[inline]
    pub fn reward(&self, displacement: Vector) -> f64 {
        let dx = displacement.x;
        if dx <= MIN_MOTION_MM {
            return 0.0;
        }
        match *self {
            RewardRule::Rightward => 1.0,
            RewardRule::Cone { half_angle_deg } => {
                if displacement.y.abs() <= dx * half_angle_deg.to_radians().tan() {
                    1.0
                } else {
                    0.0
                }
            }
        }
    }
}
