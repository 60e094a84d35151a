//! The rig options of the world (`[world.rig]`): the ways a real slide departs from the
//! paper's clean dead zone, each one parameter with a measurable meaning and a range.
//! `docs/rig-world.md` says how each is identified from tracked positions and commands.

use crate::ConfigError;
use serde::{Deserialize, Serialize};

/// The largest per-axis gain error [`RigDynamics::validate`] accepts: a stage whose
/// steps/mm is off by more than 20 % is misconfigured, not a rig to model.
pub const MAX_GAIN_ERROR: f64 = 0.2;

/// A tool and balls that move as on a rig. Lengths in mm; `step` and `dead_zone` are
/// the world's. With every field at its default (`gain_* = 1`, the rest 0 and
/// `breakaway = dead_zone`) the rig moves as the paper's world does (up to sub-steps).
///
/// Where the motion happens: the *carriage* is where the magnet really is, the stage's
/// commanded position through `gain_*` and `backlash_*`. The tool follows the carriage:
/// at rest it *sticks* until the carriage is `breakaway` from it; *sliding*, it trails
/// the carriage at `dead_zone`, closing the gap beyond that at the `lag` rate, and it
/// stops sliding when the carriage comes back within `dead_zone`. When the motion ends
/// (`World::settle`, which `World::step` does at its end) a sliding tool catches up to
/// `dead_zone` and slides on by `overshoot`, and every ball moved since the last
/// settle slides on by `ball_slide` (± `ball_slide_jitter`).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RigDynamics {
    /// Static friction, as a distance: a tool at rest starts to move only once the
    /// carriage is more than `breakaway` mm from the tool's centre (the kinetic dead
    /// zone is `dead_zone`, so `breakaway - dead_zone` is the stick-slip hysteresis;
    /// the tool then jumps towards the carriage). Measured as the largest carriage–tool
    /// distance at which a resting tool has not yet moved. Range: `dead_zone` to
    /// `dead_zone + 2 steps`. Default: `dead_zone` (no static friction beyond it).
    pub breakaway: Option<f64>,
    /// Lag, as a length of carriage travel: while sliding, the tool's excess gap
    /// (its distance to the carriage minus `dead_zone`) shrinks by a factor e for every
    /// `lag` mm the carriage travels (`excess · exp(-travel / lag)`); in steady motion
    /// the tool trails at `dead_zone + lag`. Per mm, not per call, so the stage's tick
    /// does not change it. 0 = the tool closes the gap at once. Range: 0 to 2 steps.
    pub lag: f64,
    /// Overshoot: when the motion ends (`World::settle`), a tool that was sliding
    /// catches up to `dead_zone` from the carriage and slides on `overshoot` mm
    /// further towards it, so it rests `dead_zone - overshoot` from the carriage.
    /// Range: 0 to `dead_zone`.
    pub overshoot: f64,
    /// Carriage travel per mm of commanded travel along x: the tool's displacement per
    /// step along x is `gain_x · step` when it moves with the magnet (steps/mm off by
    /// `gain_x - 1`). Applied about the magnet's start position. Range: 0.8 to 1.2.
    pub gain_x: f64,
    /// As `gain_x`, along y.
    pub gain_y: f64,
    /// Backlash of the x axis, mm: after the commanded x motion reverses, the carriage
    /// stays until the command has gone `backlash_x` mm back (the tool's first motion
    /// after an x reversal comes `backlash_x` later than without). Range: 0 to 1 step.
    pub backlash_x: f64,
    /// As `backlash_x`, for y.
    pub backlash_y: f64,
    /// Ball slide, mm: when the motion ends, each ball that moved since the last settle
    /// slides on along the direction of that motion by `ball_slide · (1 + j·u)`, u
    /// uniform in [-1, 1] (and pushes what it meets). Measured as a pushed ball's
    /// displacement beyond the tool's last contact. Range: 0 to 2 steps.
    pub ball_slide: f64,
    /// Relative jitter `j` of the ball slide: the slides are uniform over
    /// `ball_slide · [1 - j, 1 + j]` (their spread: `j · ball_slide / √3` standard
    /// deviation). Range: 0 to 1.
    pub ball_slide_jitter: f64,
}

impl Default for RigDynamics {
    fn default() -> Self {
        RigDynamics {
            breakaway: None,
            lag: 0.0,
            overshoot: 0.0,
            gain_x: 1.0,
            gain_y: 1.0,
            backlash_x: 0.0,
            backlash_y: 0.0,
            ball_slide: 0.0,
            ball_slide_jitter: 0.0,
        }
    }
}

impl RigDynamics {
    /// The breakaway distance in a world with this dead zone.
    pub fn breakaway_mm(&self, dead_zone: f64) -> f64 {
        self.breakaway.unwrap_or(dead_zone)
    }

    /// Checks each field against its physical range, given the world's step and dead
    /// zone; the error names `rig.<field>` (the caller prefixes `world.`).
    pub fn validate(&self, step: f64, dead_zone: f64) -> Result<(), ConfigError> {
        let check = |field: &'static str, v: f64, lo: f64, hi: f64, what: &str| {
            if v.is_finite() && (lo..=hi).contains(&v) {
                Ok(())
            } else {
                Err(ConfigError {
                    field,
                    expected: format!("expected {lo:.4} to {hi:.4} {what}"),
                    got: v.to_string(),
                })
            }
        };
        check(
            "rig.breakaway",
            self.breakaway_mm(dead_zone),
            dead_zone,
            dead_zone + 2.0 * step,
            "mm (dead_zone to dead_zone + 2 steps)",
        )?;
        check("rig.lag", self.lag, 0.0, 2.0 * step, "mm (0 to 2 steps)")?;
        check(
            "rig.overshoot",
            self.overshoot,
            0.0,
            dead_zone,
            "mm (0 to the dead zone)",
        )?;
        for (field, g) in [("rig.gain_x", self.gain_x), ("rig.gain_y", self.gain_y)] {
            check(
                field,
                g,
                1.0 - MAX_GAIN_ERROR,
                1.0 + MAX_GAIN_ERROR,
                "mm of carriage per mm commanded",
            )?;
        }
        for (field, b) in [
            ("rig.backlash_x", self.backlash_x),
            ("rig.backlash_y", self.backlash_y),
        ] {
            check(field, b, 0.0, step, "mm (0 to 1 step)")?;
        }
        check(
            "rig.ball_slide",
            self.ball_slide,
            0.0,
            2.0 * step,
            "mm (0 to 2 steps)",
        )?;
        check(
            "rig.ball_slide_jitter",
            self.ball_slide_jitter,
            0.0,
            1.0,
            "(a fraction of the slide)",
        )?;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn each_field_outside_its_range_is_named() {
        let (step, dz) = (2.0, 2.0);
        assert!(RigDynamics::default().validate(step, dz).is_ok());
        let cases: [(&str, RigDynamics); 9] = [
            (
                "rig.breakaway",
                RigDynamics {
                    breakaway: Some(1.9),
                    ..Default::default()
                },
            ),
            (
                "rig.lag",
                RigDynamics {
                    lag: 4.1,
                    ..Default::default()
                },
            ),
            (
                "rig.overshoot",
                RigDynamics {
                    overshoot: 2.1,
                    ..Default::default()
                },
            ),
            (
                "rig.gain_x",
                RigDynamics {
                    gain_x: 1.3,
                    ..Default::default()
                },
            ),
            (
                "rig.gain_y",
                RigDynamics {
                    gain_y: f64::NAN,
                    ..Default::default()
                },
            ),
            (
                "rig.backlash_x",
                RigDynamics {
                    backlash_x: -0.1,
                    ..Default::default()
                },
            ),
            (
                "rig.backlash_y",
                RigDynamics {
                    backlash_y: 2.5,
                    ..Default::default()
                },
            ),
            (
                "rig.ball_slide",
                RigDynamics {
                    ball_slide: 4.5,
                    ..Default::default()
                },
            ),
            (
                "rig.ball_slide_jitter",
                RigDynamics {
                    ball_slide_jitter: 1.5,
                    ..Default::default()
                },
            ),
        ];
        for (field, rig) in cases {
            let e = rig.validate(step, dz).unwrap_err();
            assert_eq!(e.field, field);
            assert!(e.expected.starts_with("expected "), "{}", e.expected);
        }
    }
}

/// Domain randomisation (`[world.randomise]`): every `every` steps training draws a
/// new world around the configured one, each listed parameter uniform over its
/// `[low, high]` range (in the field's own units); unlisted ones keep their value.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Randomise {
    /// Steps between draws (the first world is drawn at step 0).
    pub every: u64,
    pub dead_zone: Option<[f64; 2]>,
    pub breakaway: Option<[f64; 2]>,
    pub lag: Option<[f64; 2]>,
    pub overshoot: Option<[f64; 2]>,
    pub gain_x: Option<[f64; 2]>,
    pub gain_y: Option<[f64; 2]>,
    pub backlash_x: Option<[f64; 2]>,
    pub backlash_y: Option<[f64; 2]>,
    pub ball_slide: Option<[f64; 2]>,
    pub ball_slide_jitter: Option<[f64; 2]>,
}

impl Default for Randomise {
    fn default() -> Self {
        Randomise {
            every: 10_000,
            dead_zone: None,
            breakaway: None,
            lag: None,
            overshoot: None,
            gain_x: None,
            gain_y: None,
            backlash_x: None,
            backlash_y: None,
            ball_slide: None,
            ball_slide_jitter: None,
        }
    }
}

impl Randomise {
    fn ranges(&self) -> [(&'static str, Option<[f64; 2]>); 10] {
        [
            ("randomise.dead_zone", self.dead_zone),
            ("randomise.breakaway", self.breakaway),
            ("randomise.lag", self.lag),
            ("randomise.overshoot", self.overshoot),
            ("randomise.gain_x", self.gain_x),
            ("randomise.gain_y", self.gain_y),
            ("randomise.backlash_x", self.backlash_x),
            ("randomise.backlash_y", self.backlash_y),
            ("randomise.ball_slide", self.ball_slide),
            ("randomise.ball_slide_jitter", self.ball_slide_jitter),
        ]
    }

    /// The dynamics with every listed parameter at `pick(low, high)`; a breakaway below
    /// the drawn dead zone is raised to it and an overshoot beyond it lowered to it.
    pub fn draw(
        &self,
        dead_zone: f64,
        rig: RigDynamics,
        mut pick: impl FnMut(f64, f64) -> f64,
    ) -> (f64, RigDynamics) {
        let mut at = |range: Option<[f64; 2]>, v: f64| range.map_or(v, |[lo, hi]| pick(lo, hi));
        let dz = at(self.dead_zone, dead_zone);
        let mut r = RigDynamics {
            breakaway: match self.breakaway {
                Some(range) => Some(at(Some(range), 0.0)),
                None => rig.breakaway,
            },
            lag: at(self.lag, rig.lag),
            overshoot: at(self.overshoot, rig.overshoot),
            gain_x: at(self.gain_x, rig.gain_x),
            gain_y: at(self.gain_y, rig.gain_y),
            backlash_x: at(self.backlash_x, rig.backlash_x),
            backlash_y: at(self.backlash_y, rig.backlash_y),
            ball_slide: at(self.ball_slide, rig.ball_slide),
            ball_slide_jitter: at(self.ball_slide_jitter, rig.ball_slide_jitter),
        };
        r.breakaway = Some(r.breakaway_mm(dz).max(dz));
        r.overshoot = r.overshoot.min(dz);
        (dz, r)
    }

    /// Checks `every` and each range (finite, low ≤ high), and that the worlds drawn at
    /// the ranges' ends are valid (`check` validates a drawn world).
    pub fn validate(
        &self,
        dead_zone: f64,
        rig: RigDynamics,
        check: impl Fn(f64, RigDynamics) -> Result<(), ConfigError>,
    ) -> Result<(), ConfigError> {
        if self.every == 0 {
            return Err(ConfigError {
                field: "randomise.every",
                expected: "expected at least 1 step between draws".into(),
                got: "0".into(),
            });
        }
        for (field, range) in self.ranges() {
            if let Some([lo, hi]) = range
                && !(lo.is_finite() && hi.is_finite() && lo <= hi)
            {
                return Err(ConfigError {
                    field,
                    expected: "expected [low, high] with low <= high".into(),
                    got: format!("[{lo}, {hi}]"),
                });
            }
        }
        for end in [0usize, 1] {
            let (dz, r) = self.draw(dead_zone, rig, |lo, hi| [lo, hi][end]);
            check(dz, r).map_err(|e| ConfigError {
                field: "randomise",
                expected: format!(
                    "expected ranges within each field's: at their {} ends, {}: {}",
                    ["low", "high"][end],
                    e.field,
                    e.expected
                ),
                got: e.got,
            })?;
        }
        Ok(())
    }
}
