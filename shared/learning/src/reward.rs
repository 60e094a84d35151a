//! What "a ball moved towards the right" pays. The paper gives its reward "according to
//! the new state", and its states are grid cells: by default a ball earns 1 when its grid
//! column increases. Two readings on raw motion are kept as options.

use crate::Grid;
use pushq_world::Point;
use serde::{Deserialize, Serialize};

/// Reward of one ball for one step, from where it was before the step and where the
/// contacts left it, before any re-placement (measuring after would pay for pushing
/// balls off the left edge). The headless trainer and the online learner both call
/// [`RewardRule::reward`], so a table earns the same on the sim pipeline as headless.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(tag = "rule", rename_all = "kebab-case", deny_unknown_fields)]
pub enum RewardRule {
    /// 1 when the ball's absolute grid column (its state's x) increases: the default.
    /// Brushing a ball by less than a cell, or shoving it sideways, earns nothing.
    #[default]
    Cell,
    /// 1 for any motion with a positive x component.
    Rightward,
    /// 1 for motion within `half_angle_deg` of +x: pays only straight pushes.
    Cone { half_angle_deg: f64 },
}

/// Motion shorter than this is contact jitter, not a push.
const MIN_MOTION_MM: f64 = 1e-9;

impl RewardRule {
    #[inline]
    pub fn reward(&self, grid: &Grid, before: Point, after: Point) -> f64 {
        let d = after - before;
        let paid = match *self {
            RewardRule::Cell => grid.cell(after).0 > grid.cell(before).0,
            RewardRule::Rightward => d.x > MIN_MOTION_MM,
            RewardRule::Cone { half_angle_deg } => {
                d.x > MIN_MOTION_MM && d.y.abs() <= d.x * half_angle_deg.to_radians().tan()
            }
        };
        if paid { 1.0 } else { 0.0 }
    }
}
