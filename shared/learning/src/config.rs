//! The whole experiment in one TOML file: `[world]`, `[grid]`, `[agent]`, `[method]`,
//! `[reward]`, `[training]`. Every table and field is optional; missing ones take the defaults.

use crate::{AgentParams, GridConfig, MethodConfig, RewardRule};
use pushq_world::{Action, WorldConfig};
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};
use thiserror::Error;

/// How the training run reports progress.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct TrainingConfig {
    /// Steps per point of `curve.csv`: the mean step reward over this many steps.
    /// 2,000 like the paper's Fig. 8 (1,010 points over 2·10⁶ steps).
    pub window: u64,
}

impl Default for TrainingConfig {
    fn default() -> Self {
        TrainingConfig { window: 2_000 }
    }
}

#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Config {
    pub world: WorldConfig,
    pub grid: GridConfig,
    pub agent: AgentParams,
    /// How transitions become backups; parallel Q-learning unless a table says otherwise.
    pub method: MethodConfig,
    pub reward: RewardRule,
    pub training: TrainingConfig,
}

/// A config file that could not be used; each variant prints as one line.
#[derive(Debug, Error)]
pub enum ConfigFileError {
    /// The cause is part of the message, not a `source()`: printed once in `{:#}` chains.
    #[error("{}: cannot read: {error}", path.display())]
    Read {
        path: PathBuf,
        error: std::io::Error,
    },
    #[error("{}:{line}:{column}: {message}", path.display())]
    Parse {
        path: PathBuf,
        line: usize,
        column: usize,
        message: String,
    },
    #[error("{}: {field}: {message}", path.display())]
    Invalid {
        path: PathBuf,
        field: String,
        message: String,
    },
}

impl Config {
    /// Reads and validates a config file.
    pub fn load(path: &Path) -> Result<Config, ConfigFileError> {
        let text = std::fs::read_to_string(path).map_err(|error| ConfigFileError::Read {
            path: path.into(),
            error,
        })?;
        let config: Config = toml::from_str(&text).map_err(|e| {
            let offset = e.span().map_or(0, |s| s.start);
            let before = &text[..offset.min(text.len())];
            let message = e.message().replace('\n', " ");
            ConfigFileError::Parse {
                path: path.into(),
                line: before.matches('\n').count() + 1,
                column: before.len() - before.rfind('\n').map_or(0, |i| i + 1) + 1,
                // toml's "invalid type: …" does not say whose value it was: name the field.
                // A tagged table (`[method]`) is read from a buffer, without positions:
                // then the line holding the value the message quotes, if only one does.
                message: match e
                    .span()
                    .filter(|s| s.start > 0)
                    .map(|_| offset)
                    .or_else(|| line_quoted(&text, &message))
                    .and_then(|at| field_at(&text, at))
                {
                    Some(field) => format!("{field}: {message}"),
                    None => message,
                },
            }
        })?;
        config
            .validate()
            .map_err(|(field, message)| ConfigFileError::Invalid {
                path: path.into(),
                field,
                message,
            })?;
        Ok(config)
    }

    /// The first field outside its range, as `(dotted.field, what was expected)`.
    pub fn validate(&self) -> Result<(), (String, String)> {
        self.world.validate().map_err(|e| {
            (
                format!("world.{}", e.field),
                format!("{}, got {}", e.expected, e.got),
            )
        })?;
        if let Some((name, v, expected)) = self.agent.invalid() {
            return Err((
                format!("agent.{name}"),
                format!("expected a value {expected}, got {v}"),
            ));
        }
        if let Some((name, message)) = self.method.invalid() {
            return Err((format!("method.{name}"), message));
        }
        if self.grid.cells_x < 1 || self.grid.cells_y < 1 {
            return Err(("grid".into(), "expected at least one cell per axis".into()));
        }
        check_table_fits(self.grid, memory_bytes())?;
        if self.training.window == 0 {
            return Err(("training.window".into(), "expected at least 1 step".into()));
        }
        if let RewardRule::Cone { half_angle_deg } = self.reward
            && !(half_angle_deg > 0.0 && half_angle_deg < 90.0)
        {
            return Err((
                "reward.half_angle_deg".into(),
                format!("expected an angle in (0, 90) degrees, got {half_angle_deg}"),
            ));
        }
        Ok(())
    }
}

/// The dotted name (`world.objects`) of the `key = value` line holding byte `offset` of
/// `text`, under the last `[table]` header before it; `None` off such a line.
fn field_at(text: &str, offset: usize) -> Option<String> {
    let offset = offset.min(text.len());
    let start = text[..offset].rfind('\n').map_or(0, |i| i + 1);
    let line = text[start..].lines().next().unwrap_or_default();
    let (key, _) = line.split_once('=')?;
    let key = key.trim();
    if key.is_empty() || key.starts_with('[') || key.starts_with('#') {
        return None;
    }
    let table = text[..start].lines().rev().map(str::trim).find_map(|l| {
        l.strip_prefix('[')
            .and_then(|l| l.split(']').next())
            .map(|t| t.trim().trim_matches('[').to_string())
    });
    Some(match table {
        Some(t) if !t.is_empty() => format!("{t}.{key}"),
        _ => key.to_string(),
    })
}

/// The offset of the only `key = VALUE` line whose value is the one `message` quotes
/// (`invalid value: integer \`-1\`, expected usize`).
fn line_quoted(text: &str, message: &str) -> Option<usize> {
    let value = message.split('`').nth(1)?;
    let mut found = text.lines().scan(0, |at, line| {
        let start = *at;
        *at += line.len() + 1;
        Some((start, line))
    });
    let hits: Vec<usize> = found
        .by_ref()
        .filter(|(_, l)| l.split_once('=').is_some_and(|(_, v)| v.trim() == value))
        .map(|(start, _)| start)
        .collect();
    (hits.len() == 1).then(|| hits[0])
}

/// Refuses a grid whose Q table (states × actions × 8 bytes) is more than half of
/// `memory` bytes (or overflows), before anything allocates it: an allocation that
/// large aborts the process with a backtrace instead of an error.
fn check_table_fits(grid: GridConfig, memory: Option<u64>) -> Result<(), (String, String)> {
    let states = (2 * u64::from(grid.cells_x) - 1).checked_mul(2 * u64::from(grid.cells_y) - 1);
    let bytes = states.and_then(|s| s.checked_mul(Action::COUNT as u64 * 8));
    let limit = memory.map_or(DEFAULT_MEMORY, |m| m / 2);
    match bytes {
        Some(b) if b <= limit => Ok(()),
        _ => Err((
            "grid".into(),
            format!(
                "expected a table that fits in memory: {} × {} cells make {} states × {} actions = {}, more than half of this machine's {:.1} GB",
                grid.cells_x,
                grid.cells_y,
                states.map_or("more than 2^64".into(), |s| s.to_string()),
                Action::COUNT,
                bytes.map_or("more than 2^64 bytes".into(), |b| format!(
                    "{:.1} GB",
                    b as f64 / 1e9
                )),
                memory.unwrap_or(DEFAULT_MEMORY * 2) as f64 / 1e9
            ),
        )),
    }
}

/// Assumed memory where `/proc/meminfo` cannot be read.
const DEFAULT_MEMORY: u64 = 8 << 30;

/// Physical memory in bytes (`MemTotal` of `/proc/meminfo`).
fn memory_bytes() -> Option<u64> {
    let info = std::fs::read_to_string("/proc/meminfo").ok()?;
    let line = info.lines().find(|l| l.starts_with("MemTotal:"))?;
    let kib: u64 = line.split_whitespace().nth(1)?.parse().ok()?;
    kib.checked_mul(1024)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_value_of_the_wrong_type_is_named_by_its_field() {
        let text = "[agent]\nalpha = 0.1\n\n[world]\nobjects = -1\n";
        let at = text.find("-1").unwrap();
        assert_eq!(field_at(text, at).as_deref(), Some("world.objects"));
        assert_eq!(field_at("width = 3", 8).as_deref(), Some("width"));
        assert_eq!(field_at("[world\n", 3), None);
        let text = "[method]\nkind = \"dyna\"\nplanning_steps = -1\n";
        let at = line_quoted(text, "invalid value: integer `-1`, expected usize").unwrap();
        assert_eq!(field_at(text, at).as_deref(), Some("method.planning_steps"));
    }

    #[test]
    fn a_table_larger_than_memory_is_refused_with_its_size() {
        let gib = 1u64 << 30;
        assert!(check_table_fits(GridConfig::default(), Some(gib)).is_ok());
        let huge = GridConfig {
            cells_x: 100_000,
            cells_y: 100_000,
        };
        let (field, message) = check_table_fits(huge, Some(24 * gib)).unwrap_err();
        assert_eq!(field, "grid");
        assert!(message.contains("2560.0 GB"), "{message}");
        // Sizes past 2^64 bytes are refused too, not wrapped around.
        let max = GridConfig {
            cells_x: u32::MAX,
            cells_y: u32::MAX,
        };
        assert!(check_table_fits(max, Some(24 * gib)).is_err());
    }
}
