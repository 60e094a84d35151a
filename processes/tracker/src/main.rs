//! `pushq-tracker`: command line over [`pushq_tracker::run`].

use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Duration;

use clap::Parser;
use pushq_messages::{DOMAIN_ENV, Domain};
use pushq_tracker::{RunOptions, calibration_from_args, parse_plane, run};

/// Finds the tool and balls in every frame of `pushq/frames` and publishes them on `pushq/state`.
#[derive(Debug, Parser)]
#[command(version)]
struct Args {
    /// iceoryx2 domain of the pipeline.
    #[arg(long, env = DOMAIN_ENV, default_value = "pushq")]
    domain: String,
    /// TOML with a `[camera]` table (`mm_per_px` + `offset_mm`, or `homography`) and optionally a
    /// `[tracker]` table; without it, the sim's geometry (`--plane-mm`) is used.
    #[arg(long, value_name = "FILE")]
    calibration: Option<PathBuf>,
    /// Plane size fitted exactly into each frame when there is no calibration file.
    #[arg(long, value_name = "WxH", default_value = "141.34x106.0", value_parser = parse_plane)]
    plane_mm: (f64, f64),
    /// Warn when no frame arrives for this long.
    #[arg(long, value_name = "MS", default_value_t = 1000)]
    deadline_ms: u64,
    /// OpenCV worker threads (0: OpenCV's default). One is fastest at these frame sizes.
    #[arg(long, value_name = "N", default_value_t = 1)]
    opencv_threads: i32,
    /// Stop after N frames (0 = until SIGINT/SIGTERM).
    #[arg(long, value_name = "N", default_value_t = 0)]
    frames: u64,
}

fn main() -> ExitCode {
    pushq_process::run("pushq-tracker", real_main)
}

fn real_main() -> anyhow::Result<()> {
    let args = Args::parse();
    let domain = Domain::from_name(&args.domain)?;
    let (calibration, tracker) = calibration_from_args(args.calibration, args.plane_mm)?;
    if args.opencv_threads > 0 {
        opencv::core::set_num_threads(args.opencv_threads)?;
    }
    let options = RunOptions {
        calibration,
        tracker: tracker.unwrap_or_default(),
        deadline: Duration::from_millis(args.deadline_ms.max(1)),
        frames: (args.frames > 0).then_some(args.frames),
        ..RunOptions::default()
    };
    run(&domain, &options)?;
    Ok(())
}
