//! The controller's `$$` settings as pushq reads them at connect, and the check against
//! what the loop needs: one step per frame period at the configured step and feed. Each
//! step's time is GRBL's trapezoid from rest to rest (its planner blends consecutive
//! jogs, so it is never slower than this).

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
    if length <= 0.0 {
        return Duration::ZERO;
    }
    let secs = if length >= feed * feed / accel {
        length / feed + feed / accel
    } else {
        2.0 * (length / accel).sqrt()
    };
    Duration::from_secs_f64(secs)
}

/// Lowest acceleration (mm/s²) with which `length` at `feed` (mm/s) takes at most `t`
/// seconds; `None` when even an infinite acceleration cannot (the feed is too low).
fn needed_accel(length: f64, feed: f64, t: f64) -> Option<f64> {
    let cruise = length / feed;
    if cruise >= t {
        return None;
    }
    let a = feed / (t - cruise);
    // Not reaching the feed at that acceleration: the triangle profile decides.
    Some(if feed * feed / a > length {
        4.0 * length / (t * t)
    } else {
        a
    })
}

/// What a step costs on this controller.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct StepBudget {
    /// The feed pushq sends (mm/min): the requested one, or the max rate if lower.
    pub feed: f64,
    /// Longest step (a diagonal or a straight one) from rest to rest.
    pub step_time: Duration,
    /// Settings that would make a step fit the frame period: (`$110/$111`, `$120/$121`).
    pub needed_rate: f64,
    pub needed_accel: Option<f64>,
    /// Whether the settings as they are fit the loop.
    pub fits: bool,
}

/// Checks a step of `step` mm per axis (diagonals move it on both) at `feed` mm/min
/// against the max rate and acceleration: a step, from rest to rest, must fit in
/// `window` (pushq allows two frame periods: the two jogs it keeps in the controller;
/// the default feed does a diagonal in exactly one period at full speed, so no finite
/// acceleration fits a single period).
pub fn budget(rate: f64, accel: f64, step: f64, feed: f64, window: Duration) -> StepBudget {
    let t = window.as_secs_f64();
    let sent = feed.min(rate);
    let v = sent / 60.0;
    // GRBL caps a diagonal at sqrt 2 times the axis limits (limit_value_by_axis_maximum).
    let diagonal = move_time(
        step * std::f64::consts::SQRT_2,
        v.min(rate / 60.0 * std::f64::consts::SQRT_2),
        accel * std::f64::consts::SQRT_2,
    );
    let straight = move_time(step, v.min(rate / 60.0), accel);
    let step_time = diagonal.max(straight);
    let want = feed / 60.0;
    let needed_accel = match (
        needed_accel(step, want, t),
        needed_accel(step * std::f64::consts::SQRT_2, want, t),
    ) {
        (Some(a), Some(d)) => Some(a.max(d / std::f64::consts::SQRT_2)),
        _ => None,
    };
    StepBudget {
        feed: sent,
        step_time,
        needed_rate: feed,
        needed_accel,
        fits: rate >= feed && step_time.as_secs_f64() <= t + 1e-9,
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
    fn stock_grbl_cannot_step_per_frame_and_says_what_would() {
        let frame = Duration::from_millis(80);
        let b = budget(500.0, 10.0, 1.4647, 3107.0, frame);
        assert!(!b.fits);
        assert_eq!(b.feed, 500.0);
        // A diagonal at 10·sqrt2 mm/s²: 2 sqrt(2.071 / 14.14) = 0.765 s.
        assert!((b.step_time.as_secs_f64() - 0.765).abs() < 0.005, "{b:?}");
        let a = b.needed_accel.unwrap();
        let tuned = budget(3107.0, a, 1.4647, 3107.0, frame);
        assert!(tuned.fits, "{tuned:?}");
        assert!(!budget(3107.0, a * 0.9, 1.4647, 3107.0, frame).fits);
    }
}
