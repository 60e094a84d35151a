//! `pushq-learner run`: the learner of the pipeline. A step is a command the stage
//! executed: once the motor reports its motion ended, the first tracked state after it
//! backs that step up and chooses the next command; stats and atomic checkpoints on the
//! side. One WaitSet loop, which also ends on SIGINT / SIGTERM. With `--rig-domain`
//! repeated it serves several rigs, each in its own domain, all learning one table.

use crate::audit::Audit;
use crate::flags;
use crate::method::MethodArgs;
use crate::rig::{CheckpointState, RigPorts, RigStep, StepSettings};
use crate::step::StepGate;
use anyhow::{Context, Result, bail};
use clap::Args;
use pushq_learning::table_file::{self, Checkpoints, TableMeta};
use pushq_learning::{
    Agent, Collapse, CollapseGuard, Config, Grid, OnlineConfig, OnlineLearner, QTable, Zeroing,
    ZeroingGuard,
};
use pushq_messages::{DOMAIN_ENV, monotonic_ns, waitset};
use pushq_process::Throttle;
use pushq_process::values;
use std::cell::RefCell;
use std::path::{Path, PathBuf};
use std::time::Duration;
use tracing::{error, info, warn};

#[derive(Args, Debug)]
pub struct RunArgs {
    /// iceoryx2 domain of the pipeline (of its one rig, without --rig-domain).
    #[arg(long, env = DOMAIN_ENV, default_value = "pushq")]
    domain: String,
    /// Serve the rig whose pipeline runs in this iceoryx2 domain (repeatable: K of them
    /// serve K rigs, each with its own state, step and ε-greedy draws, all backing up
    /// into the one table). Without it, the one rig of --domain.
    #[arg(long, value_name = "DOMAIN")]
    rig_domain: Vec<String>,
    /// Start from a table written by `pushq-learner train` (its folder or q.npy).
    /// Without it, the learner continues from the table in --out if there is one.
    #[arg(long, value_name = "TABLE")]
    table: Option<PathBuf>,
    /// Start from an empty table. Refused when --out holds a table (it would be
    /// overwritten) unless --force.
    #[arg(long, conflicts_with = "table")]
    fresh: bool,
    /// Let --fresh, or --table, overwrite the table that --out holds (its checkpoints/
    /// and best/ stay).
    #[arg(long)]
    force: bool,
    /// Checkpoints kept in --out/checkpoints/ besides the current table and best/.
    #[arg(long, default_value_t = 5, value_parser = values::count(1usize, 1000, "checkpoints"))]
    keep: usize,
    /// Act on the table without changing it (no checkpoints).
    #[arg(long)]
    frozen: bool,
    /// TOML file with [world], [grid], [agent], [reward], [training] (as for train).
    #[arg(long, value_name = "FILE")]
    config: Option<PathBuf>,
    /// Exploration rate ε (overrides [agent] epsilon).
    #[arg(long, value_parser = flags::number)]
    epsilon: Option<f64>,
    #[command(flatten)]
    method: MethodArgs,
    /// Folder the table is checkpointed to; its curve.csv gets one line per window.
    #[arg(long, value_name = "DIR", default_value = "runs/learner")]
    out: PathBuf,
    /// Seconds between checkpoints. A checkpoint that cannot be written (a full or
    /// read-only disk) is a warning, retried at the next one.
    #[arg(long, default_value_t = 5.0, value_parser = values::seconds(0.1, 86_400.0))]
    checkpoint_s: f64,
    /// Warn when no tracked state arrives for this long.
    #[arg(long, default_value_t = 1000, value_parser = values::count(1u64, 3_600_000, "ms"))]
    state_timeout_ms: u64,
    /// A step's outcome is the first state captured this long after the motor reported
    /// its motion ended (for balls that slide on after a push).
    #[arg(long, value_name = "MS", default_value_t = 0, value_parser = values::count(0u64, 10_000, "ms"))]
    settle_ms: u64,
    /// Give up on a command (no backup) when no report of it, or of the end of its
    /// motion, came within this time; then act again.
    #[arg(long, value_name = "MS", default_value_t = 3000, value_parser = values::count(1u64, 600_000, "ms"))]
    step_timeout_ms: u64,
    #[arg(long, default_value_t = 1, value_parser = values::count(0u64, u64::MAX, "seed"))]
    seed: u64,
    /// Steps per windowed average reward: 250 is 10 s at the camera's 25 frames/s.
    #[arg(long, default_value_t = 250, value_parser = values::count(1u64, 1_000_000_000, "steps"))]
    window: u64,
    /// Tests only: sleep this many µs between receiving a state and publishing its
    /// command, so that a profiler must see the learner's compute stage slow down.
    #[arg(long, hide = true, value_name = "US", default_value_t = 0, value_parser = values::count(0u64, 10_000_000, "µs"))]
    test_delay_us: u64,
    /// Sim only: also read the sim's ground truth and log, per 10,000 steps, how the
    /// online backups differ from the ones the truth gives (rewards paid but not earned,
    /// next states, episode ends): tells tracking faults from learning faults.
    #[arg(long)]
    audit_truth: bool,
    /// Sim only, diagnostic: learn and act on the sim's ground truth instead of the
    /// tracked state (implies --audit-truth).
    #[arg(long, hide = true)]
    learn_from_truth: bool,
}

pub fn run(args: RunArgs) -> Result<()> {
    let mut config = match &args.config {
        Some(path) => Config::load(path)?,
        None => Config::default(),
    };
    config.agent.epsilon = args.epsilon.unwrap_or(config.agent.epsilon);
    config.method = args.method.resolve(config.method)?;
    flags::validate(&config)?;
    let grid = Grid::new(config.grid, &config.world);
    // Never overwrite a table this run did not load: a fresh or another table's run
    // would checkpoint over it.
    let out_holds = table_file::holds_table(&args.out);
    let elsewhere = args
        .table
        .as_ref()
        .is_some_and(|t| !same_table(t, &args.out));
    if out_holds && !args.frozen && !args.force && (args.fresh || elsewhere) {
        bail!(
            "{}: holds a table that this run would overwrite ({}); choose another --out, \
             or add --force (its checkpoints/ and best/ stay)",
            args.out.join(table_file::TABLE_FILE).display(),
            if args.fresh {
                "--fresh".to_string()
            } else {
                format!("--table {}", args.table.as_ref().unwrap().display())
            }
        );
    }
    let start_from = match &args.table {
        Some(path) => Some(path.clone()),
        None if !args.fresh && args.out.join(table_file::TABLE_FILE).exists() => {
            Some(args.out.clone())
        }
        None => None,
    };
    let mut checkpoints = Checkpoints::open(&args.out, args.keep);
    if !args.frozen {
        for done in checkpoints.tidy() {
            info!("{done}");
        }
    }
    let (table, prior_steps, start_score) = match &start_from {
        Some(path) => {
            let (table, meta) = table_file::load(path, config.grid).map_err(|e| {
                // Never a silent fall-back to an older table: say which ones there are.
                match same_table(path, &args.out) {
                    true => anyhow::anyhow!("{e}; {}", crate::restore::advice(&args.out)),
                    false => e.into(),
                }
            })?;
            info!(table = %path.display(), steps = meta.steps, "starting from a trained table");
            (table, meta.steps, meta.score)
        }
        None => {
            info!("starting from an empty table");
            (QTable::zeros(grid.states()), 0, None)
        }
    };
    let mut guard = CollapseGuard::new(
        CollapseGuard::DEFAULT_FRACTION,
        CollapseGuard::DEFAULT_WINDOWS,
        checkpoints.best().or(start_score),
    );
    let mut zeroing = ZeroingGuard::new(ZeroingGuard::DEFAULT_FRACTION);
    zeroing.push(&table);
    let mut learner = OnlineLearner::new(
        Agent::new(table, config.agent),
        grid,
        config.reward,
        OnlineConfig::default(),
        config.world.clone(),
        args.window.max(1),
        args.seed,
    );
    learner.set_learning(!args.frozen);
    learner.set_method(&config.method);
    let domains = rig_domains(&args)?;
    learner.set_rigs(domains.len());

    let audit_on = args.audit_truth || args.learn_from_truth;
    let ports = domains
        .iter()
        .map(|d| RigPorts::open(d, audit_on))
        .collect::<Result<Vec<_>>>()?;
    let mut rigs: Vec<RigStep> = (0..ports.len())
        .map(|index| {
            let gate = StepGate::new(
                Duration::from_millis(args.settle_ms),
                Duration::from_millis(args.step_timeout_ms),
            );
            let audit = audit_on.then(|| {
                Audit::new(
                    grid,
                    config.reward,
                    config.agent.gamma,
                    &config.world,
                    10_000,
                )
            });
            RigStep::new(index, gate, audit)
        })
        .collect();
    let ws = waitset()?;
    let state_guards = ports
        .iter()
        .map(|p| {
            p.states
                .attach_deadline(&ws, Duration::from_millis(args.state_timeout_ms))
        })
        .collect::<Result<Vec<_>, _>>()?;
    let tick = ws
        .attach_interval(Duration::from_secs_f64(args.checkpoint_s.max(0.1)))
        .map_err(|e| anyhow::anyhow!("attach checkpoint interval: {e:?}"))?;
    info!(
        domain = domains.join(","),
        rigs = domains.len(),
        frozen = args.frozen,
        method = config.method.name(),
        "learner running"
    );

    let mut curve = CurveFile {
        path: args.out.join("curve.csv"),
        file: None,
    };
    let mut curve_failed = Throttle::default();
    let learner = RefCell::new(learner);
    let settings = StepSettings {
        window: args.window.max(1),
        step_timeout_ms: args.step_timeout_ms,
        test_delay: Duration::from_micros(args.test_delay_us),
        learn_from_truth: args.learn_from_truth,
    };
    if !settings.test_delay.is_zero() {
        warn!(
            test_delay = ?settings.test_delay,
            "test delay: every command is held back on purpose"
        );
    }
    let mut checkpoint = CheckpointState { step: 0, at_ns: 0 };
    // The score of a checkpoint: the newest window, if one closed since the last save.
    let mut score: Option<f64> = None;
    let mut save = |learner: &OnlineLearner,
                    checkpoint: &mut CheckpointState,
                    score: Option<f64>|
     -> Result<()> {
        let meta = TableMeta {
            score,
            ..TableMeta::for_config(&config, prior_steps + learner.steps(), args.seed)
        };
        let saved = checkpoints.save(learner.agent().table(), &meta)?;
        if saved.new_best {
            info!(
                score,
                steps = meta.steps,
                "best table so far: kept in best/"
            );
        }
        *checkpoint = CheckpointState {
            step: learner.steps(),
            at_ns: monotonic_ns(),
        };
        Ok(())
    };

    let ended = pushq_messages::run(&ws, |id| -> Result<bool> {
        if let Some(r) = state_guards.iter().position(|g| id.has_event_from(g)) {
            let mut l = learner.borrow_mut();
            let window = rigs[r].on_state(&ports[r], &mut l, &settings, &checkpoint)?;
            if let Some(w) = window {
                score = Some(w.avg_reward);
                on_window(&mut guard, w.avg_reward, &args.out);
                if l.is_learning()
                    && let Err(e) = curve.push(prior_steps + w.step, w.avg_reward)
                    && let Some(held) = curve_failed.ready()
                {
                    warn!(held, "{}: {e}", curve.path.display());
                }
            }
        } else if let Some(r) = state_guards.iter().position(|g| id.has_missed_deadline(g)) {
            rigs[r].on_silence(&ports[r], &mut learner.borrow_mut(), args.state_timeout_ms);
        } else if id.has_event_from(&tick) {
            let l = learner.borrow();
            // `checkpoint.step` is what the last save held (0 at start: the loaded table).
            if l.is_learning() && l.steps() != checkpoint.step {
                // A full or read-only disk must not stop the pipeline: keep the last
                // good table and try again at the next tick.
                match save(&l, &mut checkpoint, score) {
                    Ok(()) => {
                        score = None;
                        on_checkpoint(&mut zeroing, l.agent().table(), &args.out);
                    }
                    Err(e) => warn!(
                        "{}: checkpoint at {} steps not saved, the last good table stays \
                         (its {} steps), retrying in {} s: {e:#}",
                        args.out.display(),
                        prior_steps + l.steps(),
                        prior_steps + checkpoint.step,
                        args.checkpoint_s
                    ),
                }
            }
        }
        Ok(true)
    });
    // Stop the motors before anything else, then keep what was learned.
    for (p, r) in ports.iter().zip(&rigs) {
        p.stop(r);
    }
    let l = learner.into_inner();
    for (p, r) in ports.iter().zip(&rigs) {
        r.finish(p, &l);
    }
    if l.is_learning() {
        save(&l, &mut checkpoint, score.take()).context("final checkpoint")?;
        info!(
            steps = l.steps(),
            backups = l.backups(),
            out = %args.out.display(),
            "table saved"
        );
    }
    ended.map(|_| ())
}

/// `curve.csv` in `--out` (`step,avg_reward`, as `train` writes it), one line per closed
/// window, appended: a run continues the curve of the table it continues.
struct CurveFile {
    path: PathBuf,
    file: Option<std::fs::File>,
}

impl CurveFile {
    fn push(&mut self, step: u64, avg_reward: f64) -> std::io::Result<()> {
        use std::io::Write;
        if self.file.is_none() {
            if let Some(dir) = self.path.parent() {
                std::fs::create_dir_all(dir)?;
            }
            let mut f = std::fs::OpenOptions::new()
                .create(true)
                .append(true)
                .open(&self.path)?;
            if f.metadata()?.len() == 0 {
                f.write_all(b"step,avg_reward\n")?;
            }
            self.file = Some(f);
        }
        let f = self.file.as_mut().expect("opened above");
        // One write per line: a crash loses at most the line being written.
        f.write_all(format!("{step},{avg_reward:.6}\n").as_bytes())
    }
}

/// Says so, loudly, when the windowed reward collapses (and when it comes back).
fn on_window(guard: &mut CollapseGuard, avg_reward: f64, out: &Path) {
    match guard.push(avg_reward) {
        Collapse::Started { threshold, best } => error!(
            "online reward collapsed: {} windows in a row below {threshold:.3} (half the best, \
             {best:.3}); the best table is kept in {}; `pushq-learner restore --out {}` brings \
             it back",
            CollapseGuard::DEFAULT_WINDOWS,
            out.join(table_file::BEST_DIR).display(),
            out.display()
        ),
        Collapse::Ended => warn!(avg_reward, "online reward back above half the best"),
        Collapse::Steady => {}
    }
}

/// Says so, loudly, when learning has zeroed a tenth of the table's positive values.
fn on_checkpoint(guard: &mut ZeroingGuard, table: &QTable, out: &Path) {
    match guard.push(table) {
        Zeroing::Started {
            share,
            threshold,
            at_start,
        } => error!(
            "online learning is zeroing the table: {:.1} % of its values are positive, below \
             {:.1} % (a tenth fewer than the {:.1} % it started with); the best table is kept \
             in {}; `pushq-learner restore --out {}` brings it back",
            share * 100.0,
            threshold * 100.0,
            at_start * 100.0,
            out.join(table_file::BEST_DIR).display(),
            out.display()
        ),
        Zeroing::Ended { share } => warn!(
            positive = share,
            "the table's share of positive values is back above the line"
        ),
        Zeroing::Steady => {}
    }
}

/// Whether two table paths (a folder or its q.npy) name the same table.
fn same_table(a: &Path, b: &Path) -> bool {
    let dir = |p: &Path| {
        let p = if p.is_dir() {
            p.to_path_buf()
        } else {
            p.parent().unwrap_or(Path::new(".")).to_path_buf()
        };
        p.canonicalize().unwrap_or(p)
    };
    dir(a) == dir(b)
}

/// The domains of the rigs served: each `--rig-domain` once, or the one `--domain`.
fn rig_domains(args: &RunArgs) -> Result<Vec<String>> {
    if args.rig_domain.is_empty() {
        return Ok(vec![args.domain.clone()]);
    }
    for (i, d) in args.rig_domain.iter().enumerate() {
        pushq_messages::Domain::from_name(d).map_err(|e| anyhow::anyhow!("--rig-domain: {e}"))?;
        if args.rig_domain[..i].contains(d) {
            bail!("--rig-domain {d}: given twice (one rig per domain)");
        }
    }
    Ok(args.rig_domain.clone())
}
