//! The controller's `$$` settings as pushq reads them at connect, and the check against
//! what the loop needs: one step per frame period at the configured step, whatever the
//! actions. A reversal makes GRBL stop at the junction, so the step that must fit is
//! the one from rest to rest; GRBL's junction blending (`$11`) makes straight runs and
//! turns faster, and the check reports those times too.

use std::collections::BTreeMap;
use std::time::Duration;

/// `$N=V` values read from `$$`.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct ControllerSettings {
    values: BTreeMap<u32, f64>,
}

impl ControllerSettings {
    /// Takes one line of `$$` (`$110=500.000`); false if it is not a setting line.
    pub fn absorb(&mut self, line: &str) -> bool {
        let parsed = line.strip_prefix('$').and_then(|l| {
            let (n, v) = l.split_once('=')?;
            Some((n.parse::<u32>().ok()?, v.trim().parse::<f64>().ok()?))
        });
        match parsed {
            Some((n, v)) => {
                self.values.insert(n, v);
                true
            }
            None => false,
        }
    }

    pub fn get(&self, n: u32) -> Option<f64> {
        self.values.get(&n).copied()
    }

    /// The slower of `$110`/`$111`, mm/min.
    pub fn max_rate(&self) -> Option<f64> {
        Some(self.get(110)?.min(self.get(111)?))
    }

    /// The lower of `$120`/`$121`, mm/s².
    pub fn acceleration(&self) -> Option<f64> {
        Some(self.get(120)?.min(self.get(121)?))
    }

    /// `$10` bit 0: status reports carry machine positions.
    pub fn reports_mpos(&self) -> bool {
        self.get(10).is_some_and(|m| (m as u32) & 1 != 0)
    }

    /// `$10` bit 1: status reports carry `Bf:`.
    pub fn reports_buffer(&self) -> bool {
        self.get(10).is_some_and(|m| (m as u32) & 2 != 0)
    }

    pub fn homing(&self) -> bool {
        self.get(22).is_some_and(|v| v != 0.0)
    }

    /// `$130`, `$131`: the travel GRBL's machine space spans, `[-travel, 0]`.
    pub fn travel(&self) -> Option<(f64, f64)> {
        Some((self.get(130)?, self.get(131)?))
    }
}

/// Time of a straight move of `length` mm from rest to rest at `feed` mm/s with
/// `accel` mm/s²: `s/v + v/a` when it reaches the feed, `2·sqrt(s/a)` when it does not.
pub fn move_time(length: f64, feed: f64, accel: f64) -> Duration {
    move_time_between(length, feed, accel, 0.0)
}

/// Time of a move of `length` mm that enters and leaves at `junction` mm/s (GRBL's
/// junction speed with the moves before and after it), at most `feed` mm/s, `accel`.
pub fn move_time_between(length: f64, feed: f64, accel: f64, junction: f64) -> Duration {
    if length <= 0.0 {
        return Duration::ZERO;
    }
    let j = junction.min(feed);
    // Distance to go from j to the peak and back.
    let ramp = (feed * feed - j * j) / accel;
    let secs = if length >= ramp {
        2.0 * (feed - j) / accel + (length - ramp) / feed
    } else {
        let peak = (j * j + accel * length).sqrt();
        2.0 * (peak - j) / accel
    };
    Duration::from_secs_f64(secs)
}

/// GRBL's junction speed (planner.c) between two moves at `angle_deg` to each other,
/// with junction deviation `deviation` (`$11`, mm) and acceleration `accel` along the
/// junction: 0 for a reversal, unlimited straight on.
pub fn junction_speed(angle_deg: f64, deviation: f64, accel: f64) -> f64 {
    let cos = -(angle_deg.to_radians()).cos();
    if cos > 0.999_999 {
        return 0.0;
    }
    if cos < -0.999_999 {
        return f64::INFINITY;
    }
    let sin_half = (0.5 * (1.0 - cos)).sqrt();
    (accel * deviation * sin_half / (1.0 - sin_half)).sqrt()
}

/// Share of a frame period a step may take: the rest leaves room for the command's
/// arrival jitter, so a queue of jogs drains instead of growing.
pub const STEP_SHARE: f64 = 0.9;

/// Lowest axis speed (mm/s) with which `length` mm from rest to rest takes at most `t`
/// at `accel`; `None` when no speed is fast enough (`accel < 4 length / t²`).
fn speed_for(length: f64, accel: f64, t: f64) -> Option<f64> {
    let disc = (accel * t).powi(2) - 4.0 * accel * length;
    (disc >= 0.0).then(|| (accel * t - disc.sqrt()) / 2.0)
}

/// Lowest acceleration with which `length` mm from rest to rest at most `rate` mm/s
/// takes at most `t`; `None` when even an infinite one cannot (`length / rate >= t`).
fn accel_for(length: f64, rate: f64, t: f64) -> Option<f64> {
    let triangle = 4.0 * length / (t * t);
    let cruise = length / rate;
    if cruise >= t {
        return None;
    }
    // Trapezoid at `rate`, unless the triangle that fits peaks below it.
    Some((rate / (t - cruise)).max(triangle))
}

/// What a step costs on this controller, from its settings.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct StepBudget {
    /// The feed pushq sends along the path (mm/min): the requested one, raised (auto
    /// feed) to what a step from rest needs, at most what GRBL lets a diagonal run
    /// (sqrt 2 times the axes' max rate).
    pub feed: f64,
    /// The longest step (diagonal or straight) from rest to rest: after a reversal,
    /// where GRBL's junction speed is 0, and after the stage came to rest.
    pub rest_to_rest: Duration,
    /// A step in a straight run of steps (blended at full speed).
    pub straight_run: Duration,
    /// A step between two 90° turns, at GRBL's junction speed (`$11`).
    pub turn_90: Duration,
    pub junction_90_mm_s: f64,
    /// What a step may take: [`STEP_SHARE`] of the frame period.
    pub allowed: Duration,
    /// Settings with which a step from rest fits: `$110/$111` (mm/min), `$120/$121`.
    pub needed_rate: f64,
    pub needed_accel: f64,
    /// Whether the settings as they are fit one step per frame whatever the actions.
    pub fits: bool,
}

/// Checks a step of `step` mm per axis (diagonals move it on both) against the slower
/// axis' max rate `rate` (mm/min) and acceleration `accel` (mm/s²), junction deviation
/// `deviation`: one step per `frame`, whatever the next action, needs a step from rest
/// to rest within [`STEP_SHARE`] of it (a reversal stops GRBL at the junction; its
/// junction blending makes every other sequence faster, figures alongside). `feed`
/// (mm/min) is sent as asked, or with `auto` raised to the lowest feed that fits.
pub fn budget(
    rate: f64,
    accel: f64,
    deviation: f64,
    step: f64,
    feed: f64,
    auto: bool,
    frame: Duration,
) -> StepBudget {
    let t = frame.as_secs_f64() * STEP_SHARE;
    let r = rate / 60.0;
    let root2 = std::f64::consts::SQRT_2;
    let wanted_axis = speed_for(step, accel, t).map_or(r, |v| v.min(r));
    let feed = if auto {
        feed.max(wanted_axis * root2 * 60.0)
    } else {
        feed
    }
    .min(rate * root2);
    let v = feed / 60.0;
    // Along a diagonal each axis runs at v/sqrt2, accelerates at accel; straight at
    // min(v, r). Both limits are GRBL's limit_value_by_axis_maximum.
    let diagonal = |j: f64| move_time_between(step * root2, v, accel * root2, j);
    let straight = |j: f64| move_time_between(step, v.min(r), accel, j);
    let rest_to_rest = diagonal(0.0).max(straight(0.0));
    let straight_run = diagonal(f64::INFINITY).max(straight(f64::INFINITY));
    let j90 = junction_speed(90.0, deviation, accel * root2);
    let turn_90 = diagonal(j90).max(straight(j90));
    // Enough acceleration for the triangle from rest is kept; less is raised to what
    // the max rate allows, or to the triangle's minimum.
    let least = 4.0 * step / (t * t);
    let needed_accel = if accel >= least {
        accel
    } else {
        accel_for(step, r, t).map_or(least, |a| a.max(least))
    };
    let needed_rate = speed_for(step, needed_accel.max(accel), t).unwrap_or(r) * 60.0;
    let allowed = Duration::from_secs_f64(t);
    StepBudget {
        feed,
        rest_to_rest,
        straight_run,
        turn_90,
        junction_90_mm_s: j90,
        allowed,
        needed_rate,
        needed_accel,
        fits: rest_to_rest <= allowed + Duration::from_micros(1),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn settings_lines_parse() {
        let mut s = ControllerSettings::default();
        assert!(s.absorb("$110=500.000"));
        assert!(s.absorb("$111=400.000"));
        assert!(s.absorb("$10=1"));
        assert!(!s.absorb("[VER:1.1h.20190830:]"));
        assert_eq!(s.max_rate(), Some(400.0));
        assert!(s.reports_mpos() && !s.reports_buffer());
    }

    #[test]
    fn junction_blending_and_the_rest_to_rest_step() {
        // 90° at $11 = 0.01 mm and 1000 mm/s²: sqrt(1000 · 0.01 · 0.7071 / 0.2929).
        assert!((junction_speed(90.0, 0.01, 1000.0) - 4.913).abs() < 1e-3);
        assert_eq!(junction_speed(180.0, 0.01, 1000.0), 0.0);
        assert!(junction_speed(0.0, 0.01, 1000.0).is_infinite());
        // A blended move at full speed: s/v.
        let t = move_time_between(2.0, 100.0, 1000.0, f64::INFINITY);
        assert!((t.as_secs_f64() - 0.02).abs() < 1e-9);
        assert_eq!(
            move_time_between(2.0, 100.0, 1000.0, 0.0),
            move_time(2.0, 100.0, 1000.0)
        );
    }

    #[test]
    fn stock_grbl_cannot_step_per_frame_and_says_what_would() {
        let frame = Duration::from_millis(40);
        let b = budget(500.0, 10.0, 0.01, 2.1969, 4661.0, true, frame);
        assert!(!b.fits);
        // A diagonal at 707 mm/min (each axis at 500) and 10·sqrt2 mm/s²: a triangle,
        // 2 sqrt(3.107 / 14.14) = 0.937 s.
        assert!((b.feed - 707.1).abs() < 0.1, "{b:?}");
        assert!(
            (b.rest_to_rest.as_secs_f64() - 0.937).abs() < 0.005,
            "{b:?}"
        );
        // What fits 36 ms from rest: 4 s / t² = 6781 mm/s², at its peak 122 mm/s.
        assert!((b.needed_accel - 6781.0).abs() < 1.0, "{b:?}");
        let tuned = budget(
            b.needed_rate,
            b.needed_accel,
            0.01,
            2.1969,
            4661.0,
            true,
            frame,
        );
        assert!(tuned.fits, "{tuned:?}");
        let short = budget(
            b.needed_rate,
            b.needed_accel * 0.95,
            0.01,
            2.1969,
            4661.0,
            true,
            frame,
        );
        assert!(!short.fits, "{short:?}");
    }

    #[test]
    fn recommended_settings_fit_with_the_auto_feed() {
        let frame = Duration::from_millis(40);
        let b = budget(6000.0, 10_000.0, 0.01, 2.1969, 4661.0, true, frame);
        assert!(b.fits, "{b:?}");
        // The lowest axis speed from rest in 36 ms at 10000 mm/s²: 77.9 mm/s.
        assert!(
            (b.feed - 77.9 * 60.0 * std::f64::consts::SQRT_2).abs() < 10.0,
            "{b:?}"
        );
        assert!(
            b.straight_run < b.turn_90 && b.turn_90 < b.rest_to_rest,
            "{b:?}"
        );
        // The rig: 5000 mm/min, 1500 mm/s²: a step from rest takes 76 ms.
        let rig = budget(5000.0, 1500.0, 0.01, 2.1969, 4661.0, false, frame);
        assert!(!rig.fits);
        assert!(
            (rig.rest_to_rest.as_secs_f64() - 0.0765).abs() < 0.001,
            "{rig:?}"
        );
    }
}
