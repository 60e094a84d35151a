//! `pushq-sim`: command line over [`pushq_simulation::run`].

use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Duration;

use anyhow::Context;
use clap::{Parser, ValueEnum};
use pushq_messages::{DOMAIN_ENV, Domain};
use pushq_process::values;
use pushq_simulation::{
    Latency, MAX_LATENCY, Pace, RunOptions, SimSettings, Simulator, StageModel, run,
};
use pushq_world::WorldConfig;

#[derive(Clone, Copy, Debug, ValueEnum)]
enum PaceArg {
    /// One frame every 1/fps.
    Realtime,
    /// Next frame once the command for the current one arrived.
    Lockstep,
}

#[derive(Clone, Copy, Debug, PartialEq, ValueEnum)]
enum StageArg {
    /// A command's whole step happens when it arrives (lock-step's only stage).
    Instant,
    /// GRBL's motion (feed, acceleration, blended queued jogs) in real time.
    Grbl,
    /// Follow a GRBL 1.1 controller simulated on a pseudo-terminal that pushq-motor
    /// drives (`--grbl-link`): the whole hardware path in simulation.
    GrblPty,
}

/// The simulated block-pushing rig: publishes camera frames and ground truth, moves
/// the magnet on each motor command.
#[derive(Debug, Parser)]
#[command(version)]
struct Args {
    /// iceoryx2 domain of the pipeline.
    #[arg(long, env = DOMAIN_ENV, default_value = "pushq")]
    domain: String,
    /// Experiment TOML whose `[world]` table configures the world (as pushq-learner's).
    #[arg(long, value_name = "FILE")]
    config: Option<PathBuf>,
    /// Number of balls (overrides the config).
    #[arg(long, value_name = "N", allow_negative_numbers = true,
          value_parser = values::count(0usize, pushq_messages::MAX_BALLS, "balls"))]
    objects: Option<usize>,
    /// Seed of the world's layout, re-placements and sensor noise.
    #[arg(long, value_name = "S", default_value_t = 1, allow_negative_numbers = true,
          value_parser = values::count(0u64, u64::MAX, "seed"))]
    seed: u64,
    /// The camera: `realistic` (uneven light, blur, sensor noise), `flat` (pushq's original
    /// even look) or a TOML file (`profile = "realistic"` plus any `pushq_camera::RenderConfig`
    /// field; see docs/hardware.md).
    #[arg(long, value_name = "PROFILE|FILE", default_value = "realistic")]
    camera: String,
    #[arg(long, default_value_t = 768, allow_negative_numbers = true,
          value_parser = values::count(1u32, 16_384, "pixels"))]
    width: u32,
    #[arg(long, default_value_t = 576, allow_negative_numbers = true,
          value_parser = values::count(1u32, 16_384, "pixels"))]
    height: u32,
    #[arg(long, value_enum, default_value_t = PaceArg::Realtime)]
    pace: PaceArg,
    /// Frames per second with `--pace realtime`.
    #[arg(long, default_value_t = 25.0, allow_negative_numbers = true,
          value_parser = values::rate(0.01, 10_000.0))]
    fps: f64,
    /// With `--pace lockstep`: republish the unchanged world when no command answers
    /// a frame within this time.
    #[arg(long, value_name = "MS", default_value_t = 1000, allow_negative_numbers = true,
          value_parser = values::count(1u64, 3_600_000, "ms"))]
    command_timeout_ms: u64,
    /// Stop after N frames (0 = until SIGINT/SIGTERM).
    #[arg(long, value_name = "N", default_value_t = 0, allow_negative_numbers = true,
          value_parser = values::count(0u64, 1_000_000_000_000, "frames"))]
    frames: u64,
    /// How the stage moves the magnet: `grbl` (the default at `--pace realtime`: GRBL's
    /// planner in real time, so a step takes the stage's time and frames catch it midway),
    /// `grbl-pty` (a simulated GRBL controller that pushq-motor drives) or `instant` (a
    /// whole step when the command arrives; the only one in lock-step).
    #[arg(long, value_enum)]
    stage: Option<StageArg>,
    /// With `--stage grbl`: jog feed, mm/min (pushq-motor's automatic feed at the recommended
    /// settings: the lowest at which a step from rest fits 90 % of a frame).
    #[arg(long, value_name = "MM_PER_MIN", default_value_t = 4673.0, allow_negative_numbers = true,
          value_parser = values::number(1.0, 100_000.0, "mm/min"))]
    stage_feed: f64,
    /// With `--stage grbl-pty`: where to link the simulated controller's pseudo-terminal
    /// (pushq-motor's `--port`).
    #[arg(long, value_name = "PATH", default_value = "/tmp/pushq-grbl")]
    grbl_link: PathBuf,
    /// With `--stage grbl` or `grbl-pty`: a GRBL setting, e.g. `--stage-set 120=1500` (repeatable);
    /// the stage starts from docs/hardware.md's recommended $110/$111 = 6000 mm/min,
    /// $120/$121 = 10000 mm/s², $10 = 3, $1 = 255.
    #[arg(long, value_name = "N=V")]
    stage_set: Vec<String>,
    /// A camera this late: each frame shows the world as it was this long before its
    /// `captured` stamp (exposure and transfer until the host has the frame; 0 = none).
    #[arg(long, value_name = "MS", default_value_t = 0, allow_negative_numbers = true,
          value_parser = values::count(0u64, MAX_LATENCY.as_millis() as u64, "ms"))]
    camera_latency_ms: u64,
    /// Commands reach the stage this long after the sim receives them: pushq-motor and
    /// the serial line until GRBL's `ok` (0 = at once).
    #[arg(long, value_name = "MS", allow_negative_numbers = true,
          value_parser = values::count(0u64, MAX_LATENCY.as_millis() as u64, "ms"))]
    command_latency_ms: Option<u64>,
    /// The command latency a rig's `pushq-profile` measured: the medians of its
    /// `motor_compute` and `serial_transit` in FILE (a summary.json).
    #[arg(long, value_name = "FILE", conflicts_with = "command_latency_ms")]
    latency_from: Option<PathBuf>,
    /// Publish nothing on pushq/motor: a real pushq-motor reports the commands instead.
    /// By default the sim, playing the motor, reports every command it receives.
    #[arg(long)]
    no_motor_report: bool,
}

fn main() -> ExitCode {
    pushq_process::run("pushq-sim", real_main)
}

fn real_main() -> anyhow::Result<()> {
    let args: Args = values::parse_args();
    let domain = Domain::from_name(&args.domain)?;
    let mut world = match &args.config {
        Some(path) => pushq_learning::Config::load(path)?.world,
        None => WorldConfig::default(),
    };
    if let Some(n) = args.objects {
        world.objects = n;
    }
    let settings = SimSettings {
        world,
        seed: args.seed,
        width: args.width,
        height: args.height,
        camera: pushq_simulation::RenderConfig::from_spec(&args.camera)
            .with_context(|| format!("--camera {}", args.camera))?,
        tool_at_centre: args.stage == Some(StageArg::GrblPty),
    };
    let sim = Simulator::new(&settings)?;
    let pace = match args.pace {
        PaceArg::Realtime => Pace::Realtime { fps: args.fps },
        PaceArg::Lockstep => Pace::Lockstep {
            timeout: Duration::from_millis(args.command_timeout_ms),
        },
    };
    let stage = stage_model(&args)?;
    let latency = Latency {
        camera: Duration::from_millis(args.camera_latency_ms),
        command: match &args.latency_from {
            Some(path) => {
                Latency::command_from_profile(path).with_context(|| "--latency-from".to_string())?
            }
            None => Duration::from_millis(args.command_latency_ms.unwrap_or(0)),
        },
    };
    tracing::info!(
        domain = domain.name(),
        ?pace,
        width = args.width,
        height = args.height,
        objects = settings.world.objects,
        seed = args.seed,
        camera = %args.camera,
        stage = ?stage,
        camera_latency_ms = latency.camera.as_secs_f64() * 1e3,
        command_latency_ms = latency.command.as_secs_f64() * 1e3,
        motor_reports = !args.no_motor_report,
        "pushq-sim starting"
    );
    let summary = run(
        &domain,
        sim,
        &RunOptions {
            pace,
            frames: args.frames,
            motor_reports: !args.no_motor_report,
            stage,
            latency,
        },
    )
    .with_context(|| format!("domain {}", domain.name()))?;
    tracing::info!(
        frames = summary.frames,
        commands = summary.commands_applied,
        stale = summary.stale_commands,
        invalid = summary.invalid_commands,
        timeouts = summary.timeouts,
        reports = summary.reports,
        busy = summary.busy,
        completed = summary.completions,
        mean_loop_us = summary.mean_loop_ns / 1000,
        max_loop_us = summary.max_loop_ns / 1000,
        stop = ?summary.stop,
        "pushq-sim stopped"
    );
    Ok(())
}

/// The stage of `--stage`, `--stage-feed` and `--stage-set`.
fn stage_model(args: &Args) -> anyhow::Result<StageModel> {
    let lockstep = matches!(args.pace, PaceArg::Lockstep);
    match args.stage {
        Some(StageArg::Grbl | StageArg::GrblPty) if lockstep => {
            anyhow::bail!(
                "--stage grbl and grbl-pty: need --pace realtime (lock-step has no time to move in)"
            )
        }
        Some(StageArg::Instant) => return Ok(StageModel::Instant),
        None if lockstep => return Ok(StageModel::Instant),
        _ => {}
    }
    let settings = StageModel::recommended_settings_with(&args.stage_set)?;
    Ok(match args.stage {
        Some(StageArg::GrblPty) => StageModel::GrblPty {
            link: args.grbl_link.clone(),
            settings,
        },
        _ => StageModel::Grbl {
            settings,
            feed_mm_min: args.stage_feed,
        },
    })
}
