//! `pushq-learner restore`: makes a kept checkpoint of an online learner's folder (its
//! `best/` by default) the table the next run continues from.

use anyhow::{Result, bail};
use clap::Args;
use pushq_learning::table_file::{self, BEST_DIR, CHECKPOINTS_DIR, Checkpoints};
use std::path::PathBuf;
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
    let from = if args.from == BEST_DIR {
        args.out.join(BEST_DIR)
    } else if let Ok(steps) = args.from.parse::<u64>() {
        args.out.join(CHECKPOINTS_DIR).join(steps.to_string())
    } else {
        PathBuf::from(&args.from)
    };
    if !table_file::holds_table(&from) {
        let kept: Vec<String> = checkpoints.list().iter().map(u64::to_string).collect();
        bail!(
            "{}: no table there (kept checkpoints: {}{})",
            from.display(),
            if kept.is_empty() {
                "none".into()
            } else {
                kept.join(", ")
            },
            if table_file::holds_table(&args.out.join(BEST_DIR)) {
                ", best"
            } else {
                ""
            }
        );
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
