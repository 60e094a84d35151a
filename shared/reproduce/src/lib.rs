//! The paper's four simulation experiments (Figs. 8–11), rerun on both cores, each
//! written as a CSV, a PNG with the paper's values beside ours, and one `report.md`.

pub mod analysis;
pub mod experiments;
pub mod paper;
pub mod plot;
pub mod report;

pub use experiments::{Plan, Results, run_plan};

use std::path::{Path, PathBuf};
use thiserror::Error;

#[derive(Debug, Error)]
pub enum ReproduceError {
    #[error("{}: cannot write", path.display())]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("{}: plotting failed: {message}", path.display())]
    Plot { path: PathBuf, message: String },
    #[error("{}: cannot read the plot font; install it with `apt-get install fonts-dejavu-core`", path.display())]
    Font {
        path: PathBuf,
        source: std::io::Error,
    },
}

/// Runs the plan and writes every figure and the report into `out`.
pub fn reproduce(
    plan: &Plan,
    out: &Path,
    progress: impl Fn(usize, usize) + Sync,
) -> Result<Results, ReproduceError> {
    std::fs::create_dir_all(out).map_err(|source| ReproduceError::Io {
        path: out.into(),
        source,
    })?;
    let results = run_plan(plan, progress);
    plot::load_font()?;
    report::write_all(plan, &results, out)?;
    Ok(results)
}
