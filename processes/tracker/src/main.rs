//! `pushq-tracker`: command line over [`pushq_tracking::run`] (live, the default),
//! [`pushq_tracking::offline`] (a video or image sequence to a positions CSV) and
//! [`pushq_tracking::check`] (what the tracker sees in a few frames, and what to change).

use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Duration;

use clap::{Args, Parser, Subcommand};
use pushq_messages::{DOMAIN_ENV, Domain};
use pushq_process::values;
use pushq_tracking::{
    CheckOptions, OfflineOptions, RunOptions, calibration_from_args, check, offline, parse_plane,
    run,
};

/// Finds the tool and balls in every frame of `pushq/frames` and publishes them on
/// `pushq/state` (the default, `live`), or tracks a recorded video offline.
#[derive(Debug, Parser)]
#[command(version, args_conflicts_with_subcommands = true)]
struct Cli {
    #[command(subcommand)]
    command: Option<Command>,
    #[command(flatten)]
    live: LiveArgs,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// Track pushq/frames, publish pushq/state (what `pushq-tracker` with no subcommand does).
    Live(LiveArgs),
    /// Track every frame of a video file or image sequence into a CSV
    /// `frame,id,kind,x_px,y_px,x_mm,y_mm` (frame = recorded seq, else 0-based index;
    /// id = ball track id, empty for the tool).
    Offline(OfflineArgs),
    /// Track the first frames of a video file or image sequence and report what the tracker
    /// sees (background level and spread, contrast of tool and balls, candidates by size) and
    /// which setting to change when detection is marginal.
    Check(CheckArgs),
}

#[derive(Debug, Args)]
struct CheckArgs {
    /// A video file or an image-sequence pattern, as for `offline`.
    #[arg(long, value_name = "SPEC")]
    input: String,
    /// Frames to look at.
    #[arg(long, value_name = "N", default_value_t = 10, allow_negative_numbers = true,
          value_parser = values::count(1u64, 1_000_000, "frames"))]
    frames: u64,
    #[command(flatten)]
    calibration: CalibrationArgs,
}

/// Where pixels are on the plane (both modes).
#[derive(Debug, Args)]
struct CalibrationArgs {
    /// TOML with a `[camera]` table (`mm_per_px` + `offset_mm`, or `homography`) and optionally a
    /// `[tracker]` table; without it, the sim's geometry (`--plane-mm`) is used.
    #[arg(long, value_name = "FILE")]
    calibration: Option<PathBuf>,
    /// Plane size fitted exactly into each frame when there is no calibration file
    /// [default: the sim's default world, 141.34x106.005].
    #[arg(long, value_name = "WxH", value_parser = parse_plane, allow_hyphen_values = true)]
    plane_mm: Option<(f64, f64)>,
    /// An empty-slide reference frame (`pushq-calibrate reference`): contrasts are measured
    /// against it instead of each frame's own background estimate.
    #[arg(long, value_name = "PNG")]
    reference: Option<PathBuf>,
    /// OpenCV worker threads (0: OpenCV's default). One is fastest at these frame sizes.
    #[arg(long, value_name = "N", default_value_t = 1, allow_negative_numbers = true,
          value_parser = values::count(0i32, 256, "threads"))]
    opencv_threads: i32,
}

#[derive(Debug, Args)]
struct LiveArgs {
    /// iceoryx2 domain of the pipeline.
    #[arg(long, env = DOMAIN_ENV, default_value = "pushq")]
    domain: String,
    #[command(flatten)]
    calibration: CalibrationArgs,
    /// Warn when no frame arrives for this long.
    #[arg(long, value_name = "MS", default_value_t = 1000, allow_negative_numbers = true,
          value_parser = values::count(1u64, 3_600_000, "ms"))]
    deadline_ms: u64,
    /// Stop after N frames (0 = until SIGINT/SIGTERM).
    #[arg(long, value_name = "N", default_value_t = 0, allow_negative_numbers = true,
          value_parser = values::count(0u64, 1_000_000_000_000, "frames"))]
    frames: u64,
}

#[derive(Debug, Args)]
struct OfflineArgs {
    /// A video file or an image-sequence pattern (`dir/frames_%06d.png`), as pushq-capture's
    /// --source; a recording's frames.csv next to it supplies the frame seqs.
    #[arg(long, value_name = "SPEC")]
    input: String,
    /// The positions CSV to write.
    #[arg(long, value_name = "FILE")]
    out: PathBuf,
    /// Stop with an error at a frame that cannot be used (unreadable, another size) or a gap
    /// in a numbered sequence, instead of skipping it with a warning.
    #[arg(long)]
    strict: bool,
    #[command(flatten)]
    calibration: CalibrationArgs,
}

fn main() -> ExitCode {
    pushq_process::run("pushq-tracker", real_main)
}

fn threads(n: i32) -> anyhow::Result<()> {
    if n > 0 {
        opencv::core::set_num_threads(n)?;
    }
    Ok(())
}

fn real_main() -> anyhow::Result<()> {
    let cli: Cli = values::parse_args();
    match cli.command {
        None => live(cli.live),
        Some(Command::Live(args)) => live(args),
        Some(Command::Offline(args)) => {
            let c = args.calibration;
            let (calibration, tracker) = calibration_from_args(c.calibration, c.plane_mm)?;
            threads(c.opencv_threads)?;
            offline(&OfflineOptions {
                input: args.input,
                out: args.out,
                calibration,
                tracker: tracker.unwrap_or_default(),
                strict: args.strict,
                reference: c.reference,
            })?;
            Ok(())
        }
        Some(Command::Check(args)) => {
            let c = args.calibration;
            let (calibration, tracker) = calibration_from_args(c.calibration, c.plane_mm)?;
            threads(c.opencv_threads)?;
            let report = check(&CheckOptions {
                input: args.input,
                frames: args.frames,
                calibration,
                tracker: tracker.unwrap_or_default(),
                reference: c.reference,
            })?;
            print!("{report}");
            Ok(())
        }
    }
}

fn live(args: LiveArgs) -> anyhow::Result<()> {
    let domain = Domain::from_name(&args.domain)?;
    let c = args.calibration;
    let (calibration, tracker) = calibration_from_args(c.calibration, c.plane_mm)?;
    threads(c.opencv_threads)?;
    let options = RunOptions {
        calibration,
        tracker: tracker.unwrap_or_default(),
        deadline: Duration::from_millis(args.deadline_ms.max(1)),
        frames: (args.frames > 0).then_some(args.frames),
        reference: c.reference,
        ..RunOptions::default()
    };
    run(&domain, &options)?;
    Ok(())
}
