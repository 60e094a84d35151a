//! `pushq-learner run`: the learner of the pipeline. A step is a command the stage
//! executed: once the motor reports its motion ended, the first tracked state after it
//! backs that step up and chooses the next command; stats and atomic checkpoints on the
//! side. One WaitSet loop, which also ends on SIGINT / SIGTERM.

use crate::audit::Audit;
use crate::flags;
use crate::method::MethodArgs;
use crate::step::{Answer, StepGate, Verdict};
use anyhow::{Context, Result, bail};
use clap::Args;
use pushq_learning::table_file::{self, Checkpoints, TableMeta};
use pushq_learning::{
    Agent, Collapse, CollapseGuard, Config, CurvePoint, Grid, OnlineConfig, OnlineLearner, QTable,
    SeenBall, Zeroing, ZeroingGuard,
};
use pushq_messages::{
    CommandSender, DOMAIN_ENV, Domain, LearningStats, MotorCommand, MotorReportReceiver,
    StateReceiver, StatsSender, TrackedState, TruthReceiver, monotonic_ns, waitset,
};
use pushq_process::Throttle;
use pushq_process::values;
use pushq_world::Point;
use std::cell::RefCell;
use std::path::{Path, PathBuf};
use std::time::Duration;
use tracing::{error, info, warn};

#[derive(Args, Debug)]
pub struct RunArgs {
    /// iceoryx2 domain of the pipeline.
    #[arg(long, env = DOMAIN_ENV, default_value = "pushq")]
    domain: String,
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

/// Frames between two stats messages (the status line reads them).
const STATS_EVERY: u64 = 25;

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

    let domain = Domain::from_name(&args.domain)?;
    let node = domain.node("pushq-learner")?;
    let states = StateReceiver::new(&node)?;
    let commands = CommandSender::new(&node)?;
    let reports = MotorReportReceiver::new(&node)?;
    let mut gate = StepGate::new(
        Duration::from_millis(args.settle_ms),
        Duration::from_millis(args.step_timeout_ms),
    );
    let stats = StatsSender::new(&node)?;
    let audit_on = args.audit_truth || args.learn_from_truth;
    let truths = if audit_on {
        Some(TruthReceiver::new(&node)?)
    } else {
        None
    };
    let mut audit = audit_on.then(|| {
        Audit::new(
            grid,
            config.reward,
            config.agent.gamma,
            &config.world,
            10_000,
        )
    });
    let ws = waitset()?;
    let state_guard = states.attach_deadline(&ws, Duration::from_millis(args.state_timeout_ms))?;
    let tick = ws
        .attach_interval(Duration::from_secs_f64(args.checkpoint_s.max(0.1)))
        .map_err(|e| anyhow::anyhow!("attach checkpoint interval: {e:?}"))?;
    info!(
        domain = domain.name(),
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
    let mut command_seq = 0u64;
    let (mut frames, mut last_frame) = (0u64, 0u64);
    let test_delay = Duration::from_micros(args.test_delay_us);
    if !test_delay.is_zero() {
        warn!(
            ?test_delay,
            "test delay: every command is held back on purpose"
        );
    }
    let mut seen: Vec<SeenBall> = Vec::with_capacity(pushq_messages::MAX_BALLS);
    let mut checkpoint = CheckpointState { step: 0, at_ns: 0 };
    // A stalled sim or motor would otherwise log one line per frame.
    let (mut undelivered, mut silent) = (Throttle::default(), Throttle::default());
    let mut unanswered = Throttle::default();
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
        if id.has_event_from(&state_guard) {
            // Only the newest state: after a stall, answering older frames would make
            // the sim (or the motors) replay moves that no longer fit what it sees.
            let Some(sample) = states.latest()? else {
                return Ok(true);
            };
            // The shared-memory sample itself, unless --learn-from-truth replaces it.
            let from_truth: TrackedState;
            let mut s: &TrackedState = &sample;
            if let (Some(a), Some(t)) = (audit.as_mut(), truths.as_ref()) {
                // The sim sends a frame's truth just after the frame: under load the
                // tracked state can come first, so wait for it (briefly).
                let deadline = std::time::Instant::now() + Duration::from_millis(200);
                loop {
                    t.drain(|t| a.push_truth(t))?;
                    if a.has_truth(s.frame_seq) || std::time::Instant::now() > deadline {
                        break;
                    }
                    std::thread::sleep(Duration::from_micros(50));
                }
                if args.learn_from_truth {
                    from_truth = a.as_tracked(s);
                    s = &from_truth;
                }
            }
            let mut l = learner.borrow_mut();
            // What the stage did with the last command decides whether this state ends
            // a step: reports are sent before the frames that show their outcome.
            reports.drain(|r| {
                if let Answer::NotExecuted(outcome) = gate.report(r) {
                    tracing::debug!(
                        command_seq = r.command_seq,
                        ?outcome,
                        "not executed: no backup"
                    );
                    l.interrupt();
                }
            })?;
            frames += 1;
            if frames.is_multiple_of(STATS_EVERY) {
                let _ = stats.send(stats_of(&l, &checkpoint, &gate, args.window.max(1)));
            }
            match gate.state(s.stamps.captured, monotonic_ns()) {
                Verdict::Wait => return Ok(true),
                Verdict::Act => {}
                Verdict::ActAfterTimeout => {
                    if let Some(held) = unanswered.ready() {
                        warn!(
                            held,
                            "command {command_seq}: no report of its end of motion within {} ms \
                             (is a motor, or the sim, answering on pushq/motor?); not backed up",
                            args.step_timeout_ms
                        );
                    }
                    l.interrupt();
                }
            }
            let (command, window) = step(&mut l, s, &mut seen, &mut command_seq, test_delay);
            if let Some(a) = audit.as_mut() {
                a.observe(
                    s,
                    l.transitions(),
                    l.agent().table(),
                    command.action().ok().flatten(),
                );
            }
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
            last_frame = s.frame_seq;
            match commands.send(command) {
                Ok(()) => gate.sent(
                    command.command_seq,
                    monotonic_ns(),
                    command.action == MotorCommand::STOP,
                ),
                Err(e) => {
                    // Nothing will answer it: no step to wait for.
                    l.interrupt();
                    if let Some(held) = undelivered.ready() {
                        warn!(held, "command for frame {} not delivered: {e}", s.frame_seq);
                    }
                }
            }
        } else if id.has_missed_deadline(&state_guard) {
            if let Some(held) = silent.ready() {
                warn!(held, "no tracked state for {} ms", args.state_timeout_ms);
            }
            learner.borrow_mut().interrupt();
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
    let _ = commands.send(MotorCommand::new(
        0,
        command_seq + 1,
        Default::default(),
        None,
    ));
    if let Some(a) = audit.as_ref() {
        a.finish();
    }
    let l = learner.into_inner();
    if l.is_learning() {
        save(&l, &mut checkpoint, score.take()).context("final checkpoint")?;
        info!(steps = l.steps(), out = %args.out.display(), "table saved");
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

struct CheckpointState {
    step: u64,
    at_ns: u64,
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

/// One pipeline step for one tracked frame: learn from it, answer it. Also returns the
/// reward window this step closed, if any.
fn step(
    learner: &mut OnlineLearner,
    s: &TrackedState,
    seen: &mut Vec<SeenBall>,
    command_seq: &mut u64,
    test_delay: Duration,
) -> (MotorCommand, Option<CurvePoint>) {
    let mut stamps = s.stamps;
    stamps.learner_received = monotonic_ns();
    let mut window = None;
    let action = match s.tool() {
        Some(tool) => {
            seen.clear();
            seen.extend(s.balls().iter().map(|b| SeenBall {
                id: b.id,
                at: Point::new(b.mm[0], b.mm[1]),
            }));
            let (action, closed) = learner.observe(Point::new(tool.mm[0], tool.mm[1]), seen);
            window = closed;
            Some(action)
        }
        None => {
            // Without the tool there is no state: hold still and start afresh.
            learner.interrupt();
            None
        }
    };
    *command_seq += 1;
    if !test_delay.is_zero() {
        std::thread::sleep(test_delay);
    }
    stamps.learner_published = monotonic_ns();
    (
        MotorCommand::new(s.frame_seq, *command_seq, stamps, action),
        window,
    )
}

fn stats_of(l: &OnlineLearner, c: &CheckpointState, gate: &StepGate, window: u64) -> LearningStats {
    LearningStats {
        steps: l.steps(),
        // NaN: no window has closed yet (the status line shows "-", not a false 0).
        avg_reward: l.last_point().map_or(f64::NAN, |p| p.avg_reward),
        window,
        epsilon: l.agent().params().epsilon,
        last_checkpoint_step: c.step,
        last_checkpoint_ns: c.at_ns,
        frozen: u8::from(!l.is_learning()),
        reserved: [0; 7],
        not_executed: gate.not_executed(),
        unanswered: gate.unanswered(),
    }
}
