//! `pushq-capture`: command line over [`pushq_video::capture::run`].

use std::process::ExitCode;
use std::time::Duration;

use anyhow::Context;
use clap::{Parser, ValueEnum};
use pushq_messages::{DOMAIN_ENV, Domain, PixelFormat};
use pushq_process::values;
use pushq_video::capture::{CaptureOptions, Pace, run};
use pushq_video::{SourceSpec, VideoSource};

#[derive(Clone, Copy, Debug, ValueEnum)]
enum PaceArg {
    /// A file at its frame rate (or --fps); a live source at its own rate.
    Realtime,
    /// As fast as frames decode.
    Fast,
    /// Next frame once the tracker's state for the current one arrived (exact replay).
    Lockstep,
}

#[derive(Clone, Copy, Debug, ValueEnum)]
enum FormatArg {
    /// One byte per pixel: what pushq-tracker reads.
    Grey8,
    /// Three bytes per pixel, B, G, R (reserved in the pipeline).
    Bgr8,
}

/// Publishes frames from a camera, a video file, an image sequence or a GStreamer pipeline
/// on pushq/frames, as pushq-sim does.
#[derive(Debug, Parser)]
#[command(version)]
struct Args {
    /// iceoryx2 domain of the pipeline.
    #[arg(long, env = DOMAIN_ENV, default_value = "pushq")]
    domain: String,
    /// Camera index `0`, `/dev/videoN`, a video file, an image-sequence pattern
    /// (`dir/frames_%06d.png`) or a GStreamer pipeline (contains `!`, ends in appsink).
    #[arg(long, value_name = "SPEC")]
    source: String,
    #[arg(long, value_enum, default_value_t = PaceArg::Realtime)]
    pace: PaceArg,
    /// Frame rate with `--pace realtime` (default: the file's, else 25).
    #[arg(long, value_name = "F", allow_negative_numbers = true,
          value_parser = values::rate(0.01, 1000.0))]
    fps: Option<f64>,
    /// Start the file again at its end (seqs keep counting up).
    #[arg(long = "loop")]
    looping: bool,
    #[arg(long, value_enum, default_value_t = FormatArg::Grey8)]
    format: FormatArg,
    /// Stop after N frames (0 = the whole file, or until SIGINT/SIGTERM).
    #[arg(long, value_name = "N", default_value_t = 0, allow_negative_numbers = true,
          value_parser = values::count(0u64, 1_000_000_000_000, "frames"))]
    frames: u64,
    /// With `--pace lockstep`: how long to wait for the tracker's state of a frame.
    #[arg(long, value_name = "MS", default_value_t = 2000, allow_negative_numbers = true,
          value_parser = values::count(1u64, 3_600_000, "ms"))]
    lockstep_timeout_ms: u64,
}

fn main() -> ExitCode {
    pushq_process::run("pushq-capture", real_main)
}

fn real_main() -> anyhow::Result<()> {
    let args: Args = values::parse_args();
    let domain = Domain::from_name(&args.domain)?;
    let spec = SourceSpec::parse(&args.source);
    let source = VideoSource::open(&spec)?;
    let pace = match args.pace {
        // A live source blocks in grab until its next frame: that is its real time.
        PaceArg::Realtime if spec.is_live() => Pace::Fast,
        PaceArg::Realtime => Pace::Realtime {
            fps: args.fps.or(source.fps()).unwrap_or(25.0),
        },
        PaceArg::Fast => Pace::Fast,
        PaceArg::Lockstep => Pace::Lockstep {
            timeout: Duration::from_millis(args.lockstep_timeout_ms),
        },
    };
    let format = match args.format {
        FormatArg::Grey8 => PixelFormat::GREY8,
        FormatArg::Bgr8 => PixelFormat::BGR8,
    };
    tracing::info!(
        domain = domain.name(),
        source = %spec,
        width = source.width(),
        height = source.height(),
        source_fps = ?source.fps(),
        sidecar = source.has_sidecar(),
        ?pace,
        "pushq-capture starting"
    );
    let summary = run(
        &domain,
        source,
        &CaptureOptions {
            pace,
            looping: args.looping,
            format,
            frames: args.frames,
        },
    )
    .with_context(|| format!("domain {}", domain.name()))?;
    tracing::info!(
        frames = summary.frames,
        laps = summary.laps,
        resent = summary.resent,
        unanswered = summary.unanswered,
        mean_frame_us = summary.mean_frame_ns / 1000,
        max_frame_us = summary.max_frame_ns / 1000,
        mean_publish_us = summary.mean_publish_ns / 1000,
        stop = ?summary.stop,
        "pushq-capture stopped"
    );
    Ok(())
}
