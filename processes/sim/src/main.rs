//! `pushq-sim`: command line over [`pushq_simulation::run`].

use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Duration;

use anyhow::Context;
use clap::{Parser, ValueEnum};
use pushq_messages::{DOMAIN_ENV, Domain};
use pushq_simulation::{Pace, RunOptions, SimSettings, Simulator, run};
use pushq_world::WorldConfig;

#[derive(Clone, Copy, Debug, ValueEnum)]
enum PaceArg {
    /// One frame every 1/fps.
    Realtime,
    /// Next frame once the command for the current one arrived.
    Lockstep,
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
    #[arg(long, value_name = "N")]
    objects: Option<usize>,
    /// Seed of the world's layout, re-placements and sensor noise.
    #[arg(long, value_name = "S", default_value_t = 1)]
    seed: u64,
    /// The camera: `realistic` (uneven light, blur, sensor noise), `flat` (pushq's original
    /// even look) or a TOML file (`profile = "realistic"` plus any `pushq_camera::RenderConfig`
    /// field; see docs/hardware.md).
    #[arg(long, value_name = "PROFILE|FILE", default_value = "realistic")]
    camera: String,
    #[arg(long, default_value_t = 768)]
    width: u32,
    #[arg(long, default_value_t = 576)]
    height: u32,
    #[arg(long, value_enum, default_value_t = PaceArg::Realtime)]
    pace: PaceArg,
    /// Frames per second with `--pace realtime`.
    #[arg(long, default_value_t = 25.0)]
    fps: f64,
    /// With `--pace lockstep`: republish the unchanged world when no command answers
    /// a frame within this time.
    #[arg(long, value_name = "MS", default_value_t = 1000)]
    command_timeout_ms: u64,
    /// Stop after N frames (0 = until SIGINT/SIGTERM).
    #[arg(long, value_name = "N", default_value_t = 0)]
    frames: u64,
    /// Publish nothing on pushq/motor: a real pushq-motor reports the commands instead.
    /// By default the sim, playing the motor, reports every command it receives.
    #[arg(long)]
    no_motor_report: bool,
}

fn main() -> ExitCode {
    pushq_process::run("pushq-sim", real_main)
}

fn real_main() -> anyhow::Result<()> {
    let args = Args::parse();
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
    };
    let sim = Simulator::new(&settings)?;
    let pace = match args.pace {
        PaceArg::Realtime => Pace::Realtime { fps: args.fps },
        PaceArg::Lockstep => Pace::Lockstep {
            timeout: Duration::from_millis(args.command_timeout_ms),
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
        mean_loop_us = summary.mean_loop_ns / 1000,
        max_loop_us = summary.max_loop_ns / 1000,
        stop = ?summary.stop,
        "pushq-sim stopped"
    );
    Ok(())
}
