//! `pushq-learner restore`: makes a kept checkpoint of an online learner's folder (its
//! `best/` by default) the table the next run continues from.

use anyhow::{Result, bail};
use clap::Args;
use pushq_learning::table_file::{self, BEST_DIR, CHECKPOINTS_DIR, Checkpoints};
use std::path::{Path, PathBuf};
use tracing::info;

#[derive(Args, Debug)]
pub struct RestoreArgs {
    /// The learner's folder (`run --out`).
    #[arg(long, value_name = "DIR", default_value = "runs/learner")]
    out: PathBuf,
    /// `best`, the steps of a checkpoint in DIR/checkpoints/, or any table folder.
    #[arg(long, default_value = BEST_DIR)]
    from: String,
}

pub fn run(args: RestoreArgs) -> Result<()> {
    let checkpoints = Checkpoints::open(&args.out, usize::MAX);
    for done in checkpoints.tidy() {
        info!("{done}");
    }
    let from = if args.from == BEST_DIR {
        args.out.join(BEST_DIR)
    } else if let Ok(steps) = args.from.parse::<u64>() {
        args.out.join(CHECKPOINTS_DIR).join(steps.to_string())
    } else {
        PathBuf::from(&args.from)
    };
    if !table_file::holds_table(&from) {
        bail!("{}: no table there ({})", from.display(), kept(&args.out));
    }
    let grid = table_file::read_meta(&from.join(table_file::META_FILE))?.grid;
    let meta = checkpoints.restore(&from, grid)?;
    info!(
        from = %from.display(),
        steps = meta.steps,
        score = meta.score,
        "restored: {} is this table now (the one it replaced is kept in {})",
        args.out.display(),
        args.out.join(CHECKPOINTS_DIR).display()
    );
    Ok(())
}

/// The tables of a learner's folder that load, for a message: `kept checkpoints: 1200,
/// 1400, best` (a checkpoint that does not load is not offered).
fn kept(out: &Path) -> String {
    let mut kept: Vec<String> = Checkpoints::open(out, usize::MAX)
        .loadable()
        .iter()
        .map(u64::to_string)
        .collect();
    if table_file::loads(&out.join(BEST_DIR)) {
        kept.push(BEST_DIR.into());
    }
    format!(
        "kept checkpoints that load: {}",
        if kept.is_empty() {
            "none".into()
        } else {
            kept.join(", ")
        }
    )
}

/// What to do when the current table of `out` does not load, in one clause.
pub fn advice(out: &Path) -> String {
    format!(
        "the current table of {} does not load; `pushq-learner restore --out {}` makes \
         best/ the current table, `--from STEPS` a checkpoint ({})",
        out.display(),
        out.display(),
        kept(out)
    )
}
