//! The whole experiment in one TOML file: `[world]`, `[grid]`, `[agent]`, `[reward]`,
//! `[training]`. Every table and field is optional; missing ones take the defaults.

use crate::{AgentParams, GridConfig, RewardRule};
use pushq_world::WorldConfig;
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
    pub reward: RewardRule,
    pub training: TrainingConfig,
}

/// A config file that could not be used; each variant prints as one line.
#[derive(Debug, Error)]
pub enum ConfigFileError {
    #[error("{}: cannot read: {source}", path.display())]
    Read {
        path: PathBuf,
        source: std::io::Error,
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
        let text = std::fs::read_to_string(path).map_err(|source| ConfigFileError::Read {
            path: path.into(),
            source,
        })?;
        let config: Config = toml::from_str(&text).map_err(|e| {
            let offset = e.span().map_or(0, |s| s.start);
            let before = &text[..offset.min(text.len())];
            ConfigFileError::Parse {
                path: path.into(),
                line: before.matches('\n').count() + 1,
                column: before.len() - before.rfind('\n').map_or(0, |i| i + 1) + 1,
                message: e.message().replace('\n', " "),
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
        if self.grid.cells_x < 1 || self.grid.cells_y < 1 {
            return Err(("grid".into(), "expected at least one cell per axis".into()));
        }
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
