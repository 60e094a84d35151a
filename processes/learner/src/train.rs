//! `pushq-learner train`: world and agent in-process, progress on the terminal, results
//! written atomically to `--out`. Ctrl-C stops at the next window and saves.

use anyhow::{Context, Result};
use clap::{Args, ValueEnum};
use indicatif::{ProgressBar, ProgressStyle};
use pushq_learning::table_file::{self, TableMeta, write_atomic};
use pushq_learning::train::curve_csv;
use pushq_learning::{Config, MethodConfig, ModelParams, SweepParams, Trainer};
use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Instant;

#[derive(Args, Debug)]
pub struct TrainArgs {
    /// Number of balls (overrides [world] objects).
    #[arg(long)]
    objects: Option<usize>,
    /// Steps to train.
    #[arg(long, default_value_t = 2_000_000)]
    steps: u64,
    /// Learning rate α (overrides [agent] alpha).
    #[arg(long)]
    alpha: Option<f64>,
    /// Discount γ (overrides [agent] gamma).
    #[arg(long)]
    gamma: Option<f64>,
    /// Exploration rate ε (overrides [agent] epsilon).
    #[arg(long)]
    epsilon: Option<f64>,
    /// Learning method (overrides [method] kind): parallel Q-learning, Dyna-Q, or
    /// prioritised sweeping.
    #[arg(long, value_enum)]
    method: Option<MethodKind>,
    /// dyna, ps: outcomes h kept per (state, action) pair.
    #[arg(long, value_name = "H")]
    model_outcomes: Option<usize>,
    /// dyna, ps: planning backups K after each real step (ps: at most K).
    #[arg(long, value_name = "K")]
    planning_steps: Option<usize>,
    /// dyna, ps: step size of a planning backup towards the model's mean target.
    #[arg(long)]
    planning_alpha: Option<f64>,
    /// ps: pairs queued at most.
    #[arg(long, value_name = "PAIRS")]
    queue_capacity: Option<usize>,
    /// ps: smallest relative priority |δ| / max(|target|, |q|) that is queued.
    #[arg(long)]
    priority_threshold: Option<f64>,
    #[arg(long, default_value_t = 1)]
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
}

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
    config.method = method(&args, config.method)?;
    config.validate().map_err(|(field, message)| {
        anyhow::anyhow!(
            "--{}: {message}",
            field.rsplit('.').next().unwrap_or(&field)
        )
    })?;

    let (table, prior_steps) = match &args.init {
        Some(path) => {
            let (table, meta) = table_file::load(path, config.grid)?;
            (Some(table), meta.steps)
        }
        None => (None, 0),
    };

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
    let mut curve = Vec::with_capacity((args.steps / config.training.window) as usize + 1);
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
    let meta = TableMeta::for_config(&config, prior_steps + steps, args.seed);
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

#[derive(Clone, Copy, Debug, PartialEq, ValueEnum)]
enum MethodKind {
    Q,
    Dyna,
    Ps,
}

/// The method the flags ask for: `--method` (else the config's) with its parameters from
/// the flags, else the config's own, else the defaults. A parameter the method does not
/// have is refused rather than ignored.
fn method(args: &TrainArgs, from_config: MethodConfig) -> Result<MethodConfig> {
    let kind = args.method.unwrap_or(match from_config {
        MethodConfig::Q => MethodKind::Q,
        MethodConfig::Dyna { .. } => MethodKind::Dyna,
        MethodConfig::Ps { .. } => MethodKind::Ps,
    });
    let (model, planning_steps, sweep) = match from_config {
        MethodConfig::Q => (
            ModelParams::default(),
            pushq_learning::method::DEFAULT_PLANNING_STEPS,
            SweepParams::default(),
        ),
        MethodConfig::Dyna {
            model,
            planning_steps,
        } => (model, planning_steps, SweepParams::default()),
        MethodConfig::Ps {
            model,
            planning_steps,
            sweep,
        } => (model, planning_steps, sweep),
    };
    let model = ModelParams {
        outcomes: args.model_outcomes.unwrap_or(model.outcomes),
        planning_alpha: args.planning_alpha.unwrap_or(model.planning_alpha),
    };
    let planning_steps = args.planning_steps.unwrap_or(planning_steps);
    let sweep = SweepParams {
        queue_capacity: args.queue_capacity.unwrap_or(sweep.queue_capacity),
        threshold: args.priority_threshold.unwrap_or(sweep.threshold),
    };
    let model_flags = [
        ("--model-outcomes", args.model_outcomes.is_some()),
        ("--planning-steps", args.planning_steps.is_some()),
        ("--planning-alpha", args.planning_alpha.is_some()),
    ];
    let sweep_flags = [
        ("--queue-capacity", args.queue_capacity.is_some()),
        ("--priority-threshold", args.priority_threshold.is_some()),
    ];
    let refused = match kind {
        MethodKind::Q => model_flags.iter().chain(&sweep_flags).find(|f| f.1),
        MethodKind::Dyna => sweep_flags.iter().find(|f| f.1),
        MethodKind::Ps => None,
    };
    if let Some((flag, _)) = refused {
        let name = kind.to_possible_value().expect("no skipped variants");
        anyhow::bail!("{flag}: not a parameter of --method {}", name.get_name());
    }
    Ok(match kind {
        MethodKind::Q => MethodConfig::Q,
        MethodKind::Dyna => MethodConfig::Dyna {
            model,
            planning_steps,
        },
        MethodKind::Ps => MethodConfig::Ps {
            model,
            planning_steps,
            sweep,
        },
    })
}
