//! `pushq-learner train`: world and agent in-process, progress on the terminal, results
//! written atomically to `--out`. Ctrl-C stops at the next window and saves.

use crate::flags;
use crate::method::MethodArgs;
use anyhow::{Context, Result};
use clap::Args;
use indicatif::{ProgressBar, ProgressStyle};
use pushq_learning::table_file::{self, TableMeta, write_atomic};
use pushq_learning::train::curve_csv;
use pushq_learning::{Config, Trainer};
use pushq_process::values;
use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Instant;

#[derive(Args, Debug)]
pub struct TrainArgs {
    /// Number of balls (overrides [world] objects).
    #[arg(long, value_parser = values::count(1usize, MAX_OBJECTS, "balls"))]
    objects: Option<usize>,
    /// Steps to train.
    #[arg(long, default_value_t = 2_000_000, value_parser = values::count(1u64, MAX_STEPS, "steps"))]
    steps: u64,
    /// Learning rate α (overrides [agent] alpha).
    #[arg(long, value_parser = flags::number)]
    alpha: Option<f64>,
    /// Discount γ (overrides [agent] gamma).
    #[arg(long, value_parser = flags::number)]
    gamma: Option<f64>,
    /// Exploration rate ε (overrides [agent] epsilon).
    #[arg(long, value_parser = flags::number)]
    epsilon: Option<f64>,
    #[command(flatten)]
    method: MethodArgs,
    #[arg(long, default_value_t = 1, value_parser = values::count(0u64, u64::MAX, "seed"))]
    seed: u64,
    /// TOML file with [world], [grid], [agent], [reward], [training] tables.
    #[arg(long, value_name = "FILE")]
    config: Option<PathBuf>,
    /// Continue from a table written by an earlier run (its folder or q.npy).
    #[arg(long, value_name = "TABLE")]
    init: Option<PathBuf>,
    /// Folder for curve.csv, q.npy and meta.toml.
    #[arg(long, value_name = "DIR", default_value = "runs/train")]
    out: PathBuf,
    /// No progress bar (logs and CI).
    #[arg(long)]
    quiet: bool,
    /// Evaluate the table without learning (with `--init`; `--epsilon 0` for greedy):
    /// the curve is the frozen table's reward in this config's world.
    #[arg(long)]
    frozen: bool,
}

/// Balls `--objects` accepts at most; the world's own check (discs covering at most 30 %
/// of the plane) refuses far fewer on any real plane.
const MAX_OBJECTS: usize = 100_000;
/// Steps `--steps` accepts at most: 10¹² steps are about a week at 2 M steps/s.
const MAX_STEPS: u64 = 1_000_000_000_000;

pub fn run(args: TrainArgs) -> Result<()> {
    let mut config = match &args.config {
        Some(path) => Config::load(path)?,
        None => Config::default(),
    };
    if let Some(n) = args.objects {
        config.world.objects = n;
    }
    config.agent.alpha = args.alpha.unwrap_or(config.agent.alpha);
    config.agent.gamma = args.gamma.unwrap_or(config.agent.gamma);
    config.agent.epsilon = args.epsilon.unwrap_or(config.agent.epsilon);
    config.method = args.method.resolve(config.method)?;
    flags::validate(&config)?;

    let (table, prior_steps) = match &args.init {
        Some(path) => {
            let (table, meta) = table_file::load(path, config.grid)?;
            (Some(table), meta.steps)
        }
        None => (None, 0),
    };
    // Before training, not after: a full or read-only disk would lose the whole run.
    table_file::check_writable(&args.out, table_file::table_bytes(config.grid)).context("--out")?;

    let stop = Arc::new(AtomicBool::new(false));
    let flag = stop.clone();
    ctrlc::set_handler(move || flag.store(true, Ordering::SeqCst))
        .context("installing the Ctrl-C handler")?;

    let bar = if args.quiet {
        ProgressBar::hidden()
    } else {
        ProgressBar::new(args.steps)
    };
    bar.set_style(
        ProgressStyle::with_template("{bar:40} {pos}/{len} steps  {per_sec}  {msg}  eta {eta}")
            .expect("static template"),
    );
    let mut trainer = Trainer::new(&config, table, args.seed);
    trainer.set_learning(!args.frozen);
    let windows = args.steps / config.training.window + 1;
    let mut curve = Vec::with_capacity(windows.min(1 << 20) as usize);
    let started = Instant::now();
    trainer.run(
        args.steps,
        |p| {
            curve.push(p);
            if curve.len().is_multiple_of(16) {
                bar.set_position(p.step);
                bar.set_message(format!("avg reward {:.3}", p.avg_reward));
            }
        },
        || !stop.load(Ordering::SeqCst),
    );
    bar.finish_and_clear();
    let elapsed = started.elapsed().as_secs_f64();
    let steps = trainer.steps();
    let interrupted = stop.load(Ordering::SeqCst);

    let backups_per_step = trainer.learner().backups() as f64 / steps.max(1) as f64;
    let model = trainer
        .learner()
        .model()
        .map(|m| {
            format!(
                ", model {} pairs ({:.0} MB)",
                m.pairs_seen(),
                m.bytes() as f64 / 1e6
            )
        })
        .unwrap_or_default();
    // A frozen evaluation leaves the table as it was: its step count too.
    let learned = if args.frozen { 0 } else { steps };
    let meta = TableMeta::for_config(&config, prior_steps + learned, args.seed);
    std::fs::create_dir_all(&args.out)
        .with_context(|| format!("{}: cannot create", args.out.display()))?;
    write_atomic(&args.out.join("curve.csv"), curve_csv(&curve).as_bytes())?;
    let meta = table_file::save(&args.out, &trainer.into_table(), &meta)?;
    let last = curve.last().map_or(f64::NAN, |p| p.avg_reward);
    let rewards: Vec<f64> = curve.iter().map(|p| p.avg_reward).collect();
    let plateau = pushq_learning::plateau(&rewards);
    println!(
        "{}{} steps in {:.1} s ({:.2} M steps/s), N = {}, method {}, {:.1} backups/step{model}, last window {:.3}, plateau (mean of the last {:.0} %) {:.3}; wrote {} (sha256 {})",
        if interrupted { "interrupted: " } else { "" },
        steps,
        elapsed,
        steps as f64 / elapsed / 1e6,
        config.world.objects,
        config.method.name(),
        backups_per_step,
        last,
        pushq_learning::PLATEAU_TAIL * 100.0,
        plateau,
        args.out.display(),
        &meta.table_sha256[..12],
    );
    Ok(())
}
