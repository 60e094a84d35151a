//! The delays a rig adds on top of its world: a camera shows the slide as it was during
//! its exposure, some time before the frame reaches the host, and a command reaches the
//! stage only after the motor process and the serial line. The sim plays both, so that
//! the learner meets them before it meets a rig; the command's can be read from a
//! `pushq-profile` summary measured on one.

use std::path::{Path, PathBuf};
use std::time::Duration;

/// The longest delay accepted: a camera or a serial line later than this is broken, and a
/// frame shown this late no longer tells the learner where the stage is.
pub const MAX_LATENCY: Duration = Duration::from_secs(2);

/// How late the sim shows and executes things, compared with its world.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Latency {
    /// A frame stamped `captured` at `t` shows the world as it was at `t - camera`:
    /// exposure (its middle) and transfer until the frame is in the host's memory, which
    /// is when `pushq-capture` stamps it.
    pub camera: Duration,
    /// A command the sim receives at `t` reaches the stage at `t + command`: what the
    /// profiler measures as `motor_compute` + `serial_transit` (received by pushq-motor
    /// until GRBL's `ok`). The sim's report then says `acknowledged` = `t + command`.
    pub command: Duration,
}

/// Why a latency could not be used: one line naming the file or value.
#[derive(Debug, thiserror::Error)]
pub enum LatencyError {
    #[error("{path}: cannot read: {source}")]
    Read {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("{path}: expected a pushq-profile summary.json: {message}")]
    Summary { path: PathBuf, message: String },
    #[error("{path}: no {stage} figures (was pushq-motor running while it was profiled?)")]
    Missing { path: PathBuf, stage: &'static str },
    #[error("{what}: expected 0 to {} ms, got {got_ms} ms", MAX_LATENCY.as_millis())]
    Range { what: &'static str, got_ms: f64 },
}

#[derive(serde::Deserialize)]
struct Summary {
    stages: Vec<StageFigures>,
}

#[derive(serde::Deserialize)]
struct StageFigures {
    name: String,
    p50_us: Option<f64>,
}

impl Latency {
    pub fn is_zero(&self) -> bool {
        self.camera.is_zero() && self.command.is_zero()
    }

    /// A latency of `ms` milliseconds for `what` (a flag's name), within 0..=2 s.
    pub fn checked_ms(what: &'static str, ms: f64) -> Result<Duration, LatencyError> {
        if ms.is_finite() && (0.0..=MAX_LATENCY.as_secs_f64() * 1e3).contains(&ms) {
            Ok(Duration::from_secs_f64(ms / 1e3))
        } else {
            Err(LatencyError::Range { what, got_ms: ms })
        }
    }

    /// The command latency a `pushq-profile` summary measured: the medians of
    /// `motor_compute` and `serial_transit`. The median, not the mean, because a few
    /// long waits for planner room are the stage's time, which the sim's stage plays
    /// itself. The camera's latency is not in a summary (no stamp sees the exposure).
    pub fn command_from_profile(path: &Path) -> Result<Duration, LatencyError> {
        let text = std::fs::read_to_string(path).map_err(|source| LatencyError::Read {
            path: path.to_path_buf(),
            source,
        })?;
        let summary: Summary = serde_json::from_str(&text).map_err(|e| LatencyError::Summary {
            path: path.to_path_buf(),
            message: e.to_string(),
        })?;
        let median = |stage: &'static str| {
            summary
                .stages
                .iter()
                .find(|s| s.name == stage)
                .and_then(|s| s.p50_us)
                .filter(|us| us.is_finite() && *us >= 0.0)
                .ok_or(LatencyError::Missing {
                    path: path.to_path_buf(),
                    stage,
                })
        };
        let us = median("motor_compute")? + median("serial_transit")?;
        Self::checked_ms("summary's motor_compute + serial_transit", us / 1e3)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn reads_the_command_latency_from_a_profile_summary() {
        let dir = std::env::temp_dir().join(format!("pushq-latency-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("summary.json");
        std::fs::write(
            &path,
            r#"{"version":3,"stages":[
                {"name":"frames_transit","p50_us":40.0},
                {"name":"motor_compute","p50_us":150.0},
                {"name":"serial_transit","p50_us":3350.0}]}"#,
        )
        .unwrap();
        assert_eq!(
            Latency::command_from_profile(&path).unwrap(),
            Duration::from_micros(3500)
        );
        std::fs::write(
            &path,
            r#"{"stages":[{"name":"motor_compute","p50_us":null}]}"#,
        )
        .unwrap();
        let e = Latency::command_from_profile(&path)
            .unwrap_err()
            .to_string();
        assert!(e.contains("no motor_compute figures"), "{e}");
        std::fs::write(&path, "[]").unwrap();
        let e = Latency::command_from_profile(&path)
            .unwrap_err()
            .to_string();
        assert!(e.contains("expected a pushq-profile summary.json"), "{e}");
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn refuses_latencies_no_rig_has() {
        for ms in [-1.0, f64::NAN, f64::INFINITY, 2000.5, 1e300] {
            let e = Latency::checked_ms("--camera-latency-ms", ms).unwrap_err();
            assert!(
                e.to_string()
                    .starts_with("--camera-latency-ms: expected 0 to 2000 ms")
            );
        }
        assert_eq!(
            Latency::checked_ms("x", 80.0).unwrap(),
            Duration::from_millis(80)
        );
    }
}
