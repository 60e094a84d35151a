//! `pushq-record`: command line over [`pushq_video::record::run`].

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::Context;
use clap::{Parser, ValueEnum};
use pushq_messages::{DOMAIN_ENV, Domain};
use pushq_video::record::{RecordFormat, RecordOptions, run};

#[derive(Clone, Copy, Debug, ValueEnum)]
enum FormatArg {
    /// DIR/frames_%06d.png
    Png,
    /// DIR/frames.avi (FFV1, lossless)
    Ffv1,
}

/// Records pushq/frames losslessly, with a CSV of the sim's truth and the tracker's
/// positions per frame (DIR/frames.csv). Ctrl-C finishes the files and exits 0.
#[derive(Debug, Parser)]
#[command(version)]
struct Args {
    /// iceoryx2 domain of the pipeline.
    #[arg(long, env = DOMAIN_ENV, default_value = "pushq")]
    domain: String,
    /// Folder of the recording (created; must not hold a recording already).
    #[arg(long, value_name = "DIR")]
    out: PathBuf,
    #[arg(long, value_enum, default_value_t = FormatArg::Png)]
    format: FormatArg,
    /// Stop after N recorded frames (0 = until SIGINT/SIGTERM).
    #[arg(long, value_name = "N", default_value_t = 0)]
    frames: u64,
    /// Frame rate written into an FFV1 file.
    #[arg(long, value_name = "F", default_value_t = 25.0)]
    fps: f64,
    /// zlib level of the PNG files (0 = fastest, largest; 9 = smallest, slowest).
    #[arg(long, value_name = "0-9", default_value_t = 1, value_parser = clap::value_parser!(u8).range(0..=9))]
    png_level: u8,
    /// Frames waiting for the encoder before new ones are dropped (and counted).
    #[arg(long, value_name = "N", default_value_t = 50)]
    queue: usize,
}

fn main() -> ExitCode {
    pushq_process::run("pushq-record", real_main)
}

fn real_main() -> anyhow::Result<()> {
    let args = Args::parse();
    let domain = Domain::from_name(&args.domain)?;
    let mut opts = RecordOptions::new(args.out);
    opts.format = match args.format {
        FormatArg::Png => RecordFormat::Png,
        FormatArg::Ffv1 => RecordFormat::Ffv1,
    };
    opts.frames = args.frames;
    opts.fps = args.fps;
    opts.queue = args.queue;
    opts.png_level = args.png_level;
    let s = run(&domain, &opts).with_context(|| format!("domain {}", domain.name()))?;
    tracing::info!(
        frames = s.frames,
        missed = s.missed,
        dropped = s.dropped,
        untracked = s.untracked,
        rows = s.rows,
        mean_encode_us = s.mean_encode_ns / 1000,
        max_encode_us = s.max_encode_ns / 1000,
        stop = ?s.stop,
        "pushq-record stopped"
    );
    if s.missed + s.dropped > 0 {
        tracing::warn!(
            missed = s.missed,
            dropped = s.dropped,
            "the recording has gaps (see the seq column of frames.csv)"
        );
    }
    Ok(())
}
