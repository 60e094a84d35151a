//! `pushq-record`: command line over [`pushq_video::record::run`], and `pushq-record
//! compare` over [`pushq_video::compare`] (a replay of a recording compared with it).

use std::path::PathBuf;
use std::process::ExitCode;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Duration;

use anyhow::{Context, bail};
use clap::{Parser, Subcommand, ValueEnum};
use pushq_messages::{DOMAIN_ENV, Domain, NoPipeline, wait_for_pipeline};
use pushq_process::values;
use pushq_video::compare::{self, Recorded};
use pushq_video::record::{RecordFormat, RecordOptions, run};

#[derive(Clone, Copy, Debug, ValueEnum)]
enum FormatArg {
    /// DIR/frames_%06d.png
    Png,
    /// DIR/frames.avi (FFV1, lossless)
    Ffv1,
}

/// Records pushq/frames losslessly, with a CSV of the sim's truth and the tracker's
/// positions per frame (DIR/frames.csv), each frame's capture stamp
/// (DIR/frame_stamps.csv), the motor reports with their stamps (DIR/commands.csv) and
/// the learner's stats (DIR/stats.csv). Ctrl-C finishes the files and exits 0.
#[derive(Debug, Parser)]
#[command(
    version,
    args_conflicts_with_subcommands = true,
    subcommand_negates_reqs = true
)]
struct Cli {
    #[command(subcommand)]
    command: Option<Command>,
    #[command(flatten)]
    record: Args,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// Compare a replay of a recording (launch/replay.toml) with the recording: listens to
    /// the replay's states, motor reports and stats until SIGINT / SIGTERM, then writes
    /// OUT/comparison.json and OUT/comparison.csv and prints a one-line summary.
    Compare(CompareArgs),
}

#[derive(Debug, clap::Args)]
struct CompareArgs {
    /// iceoryx2 domain of the replay.
    #[arg(long, env = DOMAIN_ENV, default_value = "pushq")]
    domain: String,
    /// Folder of the recording being replayed.
    #[arg(long, value_name = "DIR")]
    recording: PathBuf,
    /// Folder for comparison.json and comparison.csv (created).
    #[arg(long, value_name = "DIR", default_value = "runs/replay")]
    out: PathBuf,
    /// Seconds to wait for another process of the domain before refusing it.
    #[arg(long, value_name = "S", default_value_t = 5.0, value_parser = values::seconds(0.0, MAX_WAIT_S))]
    wait_s: f64,
}

#[derive(Debug, clap::Args)]
struct Args {
    /// iceoryx2 domain of the pipeline.
    #[arg(long, env = DOMAIN_ENV, default_value = "pushq")]
    domain: String,
    /// Folder of the recording (created; must not hold a recording already).
    #[arg(long, value_name = "DIR", required = true)]
    out: Option<PathBuf>,
    #[arg(long, value_enum, default_value_t = FormatArg::Png)]
    format: FormatArg,
    /// Write no images: states, truth, commands, reports and stats only (what
    /// `pushq-calibrate world` reads; such a recording cannot be replayed).
    #[arg(long, conflicts_with_all = ["format", "png_level", "encoders", "encoder_cpus", "queue"])]
    no_frames: bool,
    /// Stop after N recorded frames (0 = until SIGINT/SIGTERM).
    #[arg(long, value_name = "N", default_value_t = 0,
          value_parser = values::count(0u64, 1_000_000_000_000, "frames"))]
    frames: u64,
    /// Frame rate written into an FFV1 file.
    #[arg(long, value_name = "F", default_value_t = 25.0, value_parser = values::rate(0.01, 10_000.0))]
    fps: f64,
    /// zlib level of the PNG files (1 = OpenCV's speed settings; 9 = smallest, slowest).
    #[arg(long, value_name = "0-9", default_value_t = 1, value_parser = values::count(0u8, 9, "zlib level"))]
    png_level: u8,
    /// PNG encoder threads (each encodes and writes whole frames; FFV1 has one).
    #[arg(long, value_name = "N", default_value_t = 2, value_parser = values::count(1usize, 64, "threads"))]
    encoders: usize,
    /// CPUs the encoder threads run on, e.g. `1` or `2,3` (default: any): the CPUs the
    /// pipeline's launch file leaves free with its `cpus`.
    #[arg(long, value_name = "LIST", value_delimiter = ',',
          value_parser = values::count(0usize, MAX_CPU, "CPU"))]
    encoder_cpus: Vec<usize>,
    /// Frames waiting for the encoders before new ones are dropped (and counted).
    #[arg(long, value_name = "N", default_value_t = 250,
          value_parser = values::count(1usize, 100_000, "frames"))]
    queue: usize,
    /// Seconds to wait for another process of the domain before refusing it (the
    /// recorder listens meanwhile, so it may start before the pipeline).
    #[arg(long, value_name = "S", default_value_t = 5.0, value_parser = values::seconds(0.0, MAX_WAIT_S))]
    wait_s: f64,
}

/// The longest wait for a pipeline accepted (an hour).
const MAX_WAIT_S: f64 = 3_600.0;
/// The highest CPU number `--encoder-cpus` accepts (Linux's CPU_SETSIZE − 1).
const MAX_CPU: usize = 1023;

fn main() -> ExitCode {
    let cli: Cli = values::parse_args();
    pushq_process::run("pushq-record", || match cli.command {
        Some(Command::Compare(args)) => compare_replay(&args),
        None => record(cli.record),
    })
}

fn compare_replay(args: &CompareArgs) -> anyhow::Result<()> {
    let domain = Domain::from_name(&args.domain)?;
    // Read first: a wrong folder fails before the replay starts.
    let recorded = Recorded::load(&args.recording)?;
    let watch = Watch::start(&domain, Duration::from_secs_f64(args.wait_s));
    let replayed = compare::listen(&domain).with_context(|| format!("domain {}", domain.name()));
    if let Some(refusal) = watch.finish() {
        bail!(refusal);
    }
    let (c, rows) = compare::compare(&recorded, &replayed?);
    let [json, csv] = compare::write(&args.out, &c, &rows)?;
    tracing::info!(json = %json.display(), csv = %csv.display(), "comparison written");
    println!("{}", c.summary());
    Ok(())
}

fn record(args: Args) -> anyhow::Result<()> {
    let domain = Domain::from_name(&args.domain)?;
    let mut opts = RecordOptions::new(args.out.expect("clap requires --out"));
    opts.format = match args.format {
        FormatArg::Png => RecordFormat::Png,
        FormatArg::Ffv1 => RecordFormat::Ffv1,
    };
    opts.frames = args.frames;
    opts.fps = args.fps;
    opts.queue = args.queue;
    opts.png_level = args.png_level;
    opts.encoders = args.encoders;
    opts.encoder_cpus = args.encoder_cpus;
    opts.images = !args.no_frames;
    let created = !opts.out.exists();
    let watch = Watch::start(&domain, Duration::from_secs_f64(args.wait_s));
    let s = run(&domain, &opts).with_context(|| format!("domain {}", domain.name()));
    if let Some(refusal) = watch.finish() {
        // Nothing was recorded: leave no empty recording behind.
        if created && s.as_ref().is_ok_and(|s| s.frames == 0) {
            let _ = std::fs::remove_dir_all(&opts.out);
        }
        bail!(refusal);
    }
    let s = s?;
    tracing::info!(
        frames = s.frames,
        missed = s.missed,
        dropped = s.dropped,
        untracked = s.untracked,
        rows = s.rows,
        commands = s.commands,
        mean_encode_us = s.encode.encode_ns.checked_div(s.encode.frames).unwrap_or(0) / 1000,
        max_encode_us = s.encode.encode_max_ns / 1000,
        mean_write_us = s.encode.write_ns.checked_div(s.encode.frames).unwrap_or(0) / 1000,
        max_write_us = s.encode.write_max_ns / 1000,
        max_queue = s.max_queue,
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

/// Refuses a domain in which no other process comes alive within the wait (a typo'd
/// `--domain` would otherwise record nothing, forever). The recorder listens meanwhile,
/// so it may start before its pipeline: a thread waits beside it and, when the wait
/// fails, ends the recording as Ctrl-C would.
struct Watch {
    refusal: Arc<Mutex<Option<NoPipeline>>>,
    done: Arc<AtomicBool>,
}

impl Watch {
    fn start(domain: &Domain, wait: Duration) -> Watch {
        let refusal = Arc::new(Mutex::new(None));
        let done = Arc::new(AtomicBool::new(false));
        let (d, r, stop) = (domain.clone(), refusal.clone(), done.clone());
        std::thread::spawn(move || {
            // The recorder's own node is one live node: a pipeline is more.
            if let Err(e) = wait_for_pipeline(&d, wait, 1) {
                *r.lock().unwrap() = Some(e);
                if !stop.load(Ordering::SeqCst) {
                    // SAFETY: kill(2) on this process; its WaitSet turns SIGTERM into
                    // the end of the recording loop.
                    unsafe { libc::kill(libc::getpid(), libc::SIGTERM) };
                }
            }
        });
        Watch { refusal, done }
    }

    /// The refusal, if the watch ended the recording.
    fn finish(self) -> Option<NoPipeline> {
        self.done.store(true, Ordering::SeqCst);
        self.refusal.lock().unwrap().take()
    }
}
