//! `pushq-record`: command line over [`pushq_video::record::run`].

use std::path::PathBuf;
use std::process::ExitCode;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use anyhow::{Context, bail};
use clap::{Parser, ValueEnum};
use pushq_messages::{DOMAIN_ENV, Domain, domains_on_host};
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
    /// Seconds to wait for another process of the domain before refusing it (the
    /// recorder listens meanwhile, so it may start before the pipeline).
    #[arg(long, value_name = "S", default_value_t = 5.0)]
    wait_s: f64,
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
    let created = !opts.out.exists();
    let watch = Watch::start(&domain, Duration::from_secs_f64(args.wait_s.max(0.0)));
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

/// Refuses a domain in which no other process comes alive within the wait (a typo'd
/// `--domain` would otherwise record nothing, forever): a thread that, when the wait ends
/// with this process's node the only live one, ends the recording as Ctrl-C would.
struct Watch {
    refusal: Arc<std::sync::Mutex<Option<String>>>,
    done: Arc<AtomicBool>,
}

impl Watch {
    fn start(domain: &Domain, wait: Duration) -> Watch {
        let refusal = Arc::new(std::sync::Mutex::new(None));
        let done = Arc::new(AtomicBool::new(false));
        let (d, r, stop) = (domain.clone(), refusal.clone(), done.clone());
        std::thread::spawn(move || {
            let start = Instant::now();
            // This process's own node is one: a pipeline is a second.
            while !others_alive(&d) {
                if stop.load(Ordering::SeqCst) {
                    return;
                }
                if start.elapsed() >= wait {
                    *r.lock().unwrap() = Some(no_pipeline(&d, wait));
                    if !stop.load(Ordering::SeqCst) {
                        // SAFETY: kill(2) on this process; its WaitSet turns SIGTERM into
                        // the end of the recording loop.
                        unsafe { libc::kill(libc::getpid(), libc::SIGTERM) };
                    }
                    return;
                }
                std::thread::sleep(Duration::from_millis(100));
            }
        });
        Watch { refusal, done }
    }

    /// The refusal, if the watch ended the recording.
    fn finish(self) -> Option<String> {
        self.done.store(true, Ordering::SeqCst);
        self.refusal.lock().unwrap().take()
    }
}

fn others_alive(d: &Domain) -> bool {
    d.node_counts().is_ok_and(|c| c.alive >= 2)
}

fn no_pipeline(domain: &Domain, wait: Duration) -> String {
    let running: Vec<String> = domains_on_host()
        .into_iter()
        .filter(|n| n != domain.name())
        .filter(|n| Domain::from_name(n).is_ok_and(|d| d.node_counts().is_ok_and(|c| c.alive > 0)))
        .collect();
    format!(
        "domain {}: no running pipeline (no other live process after {} s); running domains: {}",
        domain.name(),
        wait.as_secs_f64(),
        if running.is_empty() {
            "none".to_string()
        } else {
            running.join(", ")
        }
    )
}
