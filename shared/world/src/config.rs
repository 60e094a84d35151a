//! World parameters: one struct, loadable from the `[world]` table of a TOML file.
//! Every default is the paper's value where it gives one, and a stated choice where not.

use crate::{Millimetres, Randomise, RigDynamics};
use serde::{Deserialize, Serialize};
use thiserror::Error;

/// A world parameter that cannot describe a physical world.
#[derive(Debug, Error, PartialEq)]
#[error("world.{field}: {expected}, got {got}")]
pub struct ConfigError {
    pub field: &'static str,
    pub expected: String,
    pub got: String,
}

/// When a ball counts as having left the plane and is put back at a random free spot.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum EdgeRule {
    /// When its disc reaches an edge: the paper's "When an object reaches an edge of the
    /// plane, it is put back". No ball rests where its disc overhangs an edge.
    #[default]
    Disc,
    /// When its centre leaves the plane (pushq's first rule). A ball can then rest in a
    /// corner, half off the slide, for millions of steps.
    Centre,
}

/// The largest dead zone [`WorldConfig::validate`] accepts, in steps. Beyond about 4
/// steps a random walk of the magnet hardly moves the tool (notes: dz/step = 8 learned
/// nothing), and the no-parked-ball test runs at this bound.
pub const MAX_DEAD_ZONE_STEPS: f64 = 4.0;

/// The shortest length [`WorldConfig::validate`] accepts, in mm: finer than the stage
/// can move or the camera can see, a world is no model of the rig.
pub const MIN_LENGTH_MM: f64 = 0.01;
/// The longest side of the plane [`WorldConfig::validate`] accepts, in mm (the rig's
/// slide is 141 × 106 mm).
pub const MAX_SIDE_MM: f64 = 1000.0;
/// A step is at most this fraction of the plane's shorter side: with fewer steps across,
/// the tool jumps over balls instead of pushing them.
pub const MIN_STEPS_PER_SIDE: f64 = 10.0;

/// A length as a message shows it: `1e308`, not 309 digits.
fn show(v: f64) -> String {
    if v != 0.0 && !(1e-3..1e6).contains(&v.abs()) {
        format!("{v:e}")
    } else {
        v.to_string()
    }
}

/// Geometry and dynamics of the simulated slide.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct WorldConfig {
    /// Plane width. Fig. 7 is 764 px at 0.185 mm/px = 141.3 mm.
    pub width: Millimetres,
    /// Plane height. Fig. 7 is 573 px at 0.185 mm/px = 106.0 mm.
    pub height: Millimetres,
    /// Tool disc diameter: the paper's 5 mm steel cylinder, 5.5 mm as drawn in Fig. 7.
    pub tool_diameter: Millimetres,
    /// Ball disc diameter: 3.7 mm as drawn in Fig. 7 (the rig's balls are 3–4 mm).
    pub ball_diameter: Millimetres,
    /// Magnet travel per action along each driven axis. Not published. Three cells of
    /// the paper's 193-cell state grid (2.20 mm): of the steps swept (1.5–4 cells, with
    /// the dead zone), it makes learning take off when Fig. 8's does (half its plateau
    /// at ≈0.6 M steps); two cells take off twice as late, four twice as early
    /// (docs/reproduction.md, "Unpublished parameters").
    pub step: Millimetres,
    /// Radius of the dead zone: the tool does not move while the magnet stays within
    /// this distance of it. Not published. One step, chosen with the step: after a
    /// reversal the magnet then passes over the tool before dragging it back, the
    /// hysteresis the thesis describes ("the tool does not move until the magnet has
    /// passed under it").
    pub dead_zone: Millimetres,
    /// Number of balls on the slide (the paper's N; 10 in Figs. 8–10).
    pub objects: usize,
    /// When a ball is put back: when its disc reaches an edge (the paper's rule).
    pub edge_rule: EdgeRule,
    /// A world closer to a rig (`[world.rig]`): friction, lag, overshoot, per-axis gain
    /// and backlash, sliding balls. None (the default) is the paper's world, stepped
    /// exactly as before these options existed.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub rig: Option<RigDynamics>,
    /// Domain randomisation for training (`[world.randomise]`): worlds drawn around this
    /// one every `every` steps. Only `pushq-learner train` reads it; None draws nothing.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub randomise: Option<Randomise>,
}

impl Default for WorldConfig {
    fn default() -> Self {
        let width = 764.0 * 0.185;
        WorldConfig {
            width: Millimetres(width),
            height: Millimetres(573.0 * 0.185),
            tool_diameter: Millimetres(5.5),
            ball_diameter: Millimetres(3.7),
            step: Millimetres(3.0 * width / 193.0),
            dead_zone: Millimetres(3.0 * width / 193.0),
            objects: 10,
            edge_rule: EdgeRule::Disc,
            rig: None,
            randomise: None,
        }
    }
}

impl WorldConfig {
    pub fn tool_radius(&self) -> f64 {
        self.tool_diameter.0 / 2.0
    }

    pub fn ball_radius(&self) -> f64 {
        self.ball_diameter.0 / 2.0
    }

    /// Checks that the parameters describe a world the step function handles.
    pub fn validate(&self) -> Result<(), ConfigError> {
        let positive = |field: &'static str, v: Millimetres| {
            if v.0.is_finite() && v.0 > 0.0 {
                Ok(())
            } else {
                Err(ConfigError {
                    field,
                    expected: "a positive length in mm".into(),
                    got: show(v.0),
                })
            }
        };
        positive("width", self.width)?;
        positive("height", self.height)?;
        positive("tool_diameter", self.tool_diameter)?;
        positive("ball_diameter", self.ball_diameter)?;
        positive("step", self.step)?;
        for (field, v) in [("width", self.width), ("height", self.height)] {
            if !(MIN_LENGTH_MM..=MAX_SIDE_MM).contains(&v.0) {
                return Err(ConfigError {
                    field,
                    expected: format!(
                        "a side from {MIN_LENGTH_MM} to {MAX_SIDE_MM} mm (a slide under a camera)"
                    ),
                    got: show(v.0),
                });
            }
        }
        let side = self.width.0.min(self.height.0);
        let max_step = side / MIN_STEPS_PER_SIDE;
        if !(MIN_LENGTH_MM..=max_step).contains(&self.step.0) {
            return Err(ConfigError {
                field: "step",
                expected: format!(
                    "a step from {MIN_LENGTH_MM} mm to 1/{MIN_STEPS_PER_SIDE} of the plane's \
                     shorter side ({max_step} mm)"
                ),
                got: show(self.step.0),
            });
        }
        for (field, v) in [
            ("tool_diameter", self.tool_diameter),
            ("ball_diameter", self.ball_diameter),
        ] {
            if v.0 < MIN_LENGTH_MM {
                return Err(ConfigError {
                    field,
                    expected: format!("a diameter of at least {MIN_LENGTH_MM} mm"),
                    got: show(v.0),
                });
            }
        }
        let max_dead_zone = MAX_DEAD_ZONE_STEPS * self.step.0;
        if !(self.dead_zone.0.is_finite()
            && self.dead_zone.0 >= 0.0
            && self.dead_zone.0 <= max_dead_zone)
        {
            return Err(ConfigError {
                field: "dead_zone",
                expected: format!(
                    "a length from 0 to {MAX_DEAD_ZONE_STEPS} steps ({max_dead_zone} mm)"
                ),
                got: show(self.dead_zone.0),
            });
        }
        if self.tool_diameter.0 >= side {
            return Err(ConfigError {
                field: "tool_diameter",
                expected: format!(
                    "expected a tool smaller than the plane's shorter side ({side} mm)"
                ),
                got: show(self.tool_diameter.0),
            });
        }
        // Checked before the coverage below, which would blame `objects` for one big ball.
        if self.ball_diameter.0 >= side {
            return Err(ConfigError {
                field: "ball_diameter",
                expected: format!(
                    "expected a ball smaller than the plane's shorter side ({side} mm)"
                ),
                got: show(self.ball_diameter.0),
            });
        }
        if self.objects == 0 {
            return Err(ConfigError {
                field: "objects",
                expected: "expected at least 1 ball (nothing to push otherwise)".into(),
                got: "0".into(),
            });
        }
        // Keep the plane mostly free: re-placement needs room to find a free spot.
        let plane = self.width.0 * self.height.0;
        let discs = std::f64::consts::PI
            * (self.tool_radius().powi(2) + self.objects as f64 * self.ball_radius().powi(2));
        if discs > 0.3 * plane {
            return Err(ConfigError {
                field: "objects",
                expected: "discs covering at most 30 % of the plane".into(),
                got: self.objects.to_string(),
            });
        }
        if let Some(rig) = &self.rig {
            rig.validate(self.step.0, self.dead_zone.0)?;
        }
        if let Some(randomise) = &self.randomise {
            let step = self.step.0;
            randomise.validate(self.dead_zone.0, self.rig.unwrap_or_default(), |dz, rig| {
                let dead_zone = MAX_DEAD_ZONE_STEPS * step;
                if !(0.0..=dead_zone).contains(&dz) {
                    return Err(ConfigError {
                        field: "dead_zone",
                        expected: format!("a length from 0 to {dead_zone} mm"),
                        got: show(dz),
                    });
                }
                rig.validate(step, dz)
            })?;
        }
        Ok(())
    }
}
