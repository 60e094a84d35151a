//! `pushq-calibrate`: writes the `[camera]` table the tracker reads with `--calibration`,
//! either fitted to reference points clicked in a camera image or the sim's exact geometry.

use std::path::{Path, PathBuf};
use std::process::ExitCode;

use anyhow::Context;
use clap::{Parser, Subcommand};
use pushq_camera::{CameraModel, fit_homography, read_reference_points, write_calibration};
use pushq_vision::{TrackResult, Tracker, TrackerConfig};
use pushq_world::WorldConfig;
use tracing::{info, warn};

/// A fit whose points disagree with it by more than this is probably a mis-clicked point.
const SUSPICIOUS_RMS_PX: f64 = 1.0;

#[derive(Debug, Parser)]
#[command(
    version,
    about = "Computes the pixel -> millimetre mapping for pushq-tracker --calibration"
)]
struct Args {
    #[command(subcommand)]
    mode: Mode,
}

#[derive(Debug, Subcommand)]
enum Mode {
    /// Fits a homography to ≥ 4 reference points (`[[point]] px = [u, v]  mm = [x, y]`).
    Points {
        /// The reference-point TOML file.
        file: PathBuf,
        /// Where to write the calibration (hardware.toml's tracker reads runs/calibration.toml).
        #[arg(long, default_value = "runs/calibration.toml")]
        out: PathBuf,
    },
    /// Captures an empty-slide reference frame for `pushq-tracker --reference`: the mean of
    /// `--frames` frames of the lit slide with no tool or ball in view, as a 16-bit grey PNG.
    /// An average in which the tracker finds a ball or the tool is refused and not written.
    Reference {
        /// Camera index, /dev/videoN, video file or image-sequence pattern (as pushq-capture).
        #[arg(long, value_name = "SPEC", default_value = "0")]
        input: String,
        /// Frames to average (the noise falls as 1/√N).
        #[arg(long, value_name = "N", default_value_t = 32)]
        frames: u64,
        #[arg(long, default_value = "runs/reference.png")]
        out: PathBuf,
        /// The camera calibration (as `pushq-tracker --calibration`): the ball and tool sizes
        /// in pixels the capture looks for objects left in view with; without it, the sim's
        /// geometry (`--plane-mm`).
        #[arg(long, value_name = "FILE")]
        calibration: Option<PathBuf>,
        /// Plane size fitted exactly into each frame when there is no calibration file
        /// [default: the sim's default world, 141.34x106.005].
        #[arg(long, value_name = "WxH", value_parser = pushq_tracking::parse_plane)]
        plane_mm: Option<(f64, f64)>,
        /// Write the reference even when balls or the tool are seen in it (with a warning).
        #[arg(long)]
        allow_objects: bool,
    },
    /// Writes the sim's exact mapping: the world's plane fitted into its frames.
    Sim {
        /// Experiment TOML whose `[world]` table the sim runs (as `pushq-sim --config`).
        #[arg(long, value_name = "FILE")]
        config: Option<PathBuf>,
        /// Frame width in pixels (as `pushq-sim --width`).
        #[arg(long, default_value_t = 768)]
        width: usize,
        /// Frame height in pixels (as `pushq-sim --height`).
        #[arg(long, default_value_t = 576)]
        height: usize,
        #[arg(long, default_value = "runs/calibration.toml")]
        out: PathBuf,
    },
}

fn main() -> ExitCode {
    pushq_process::run("pushq-calibrate", real_main)
}

fn real_main() -> anyhow::Result<()> {
    match Args::parse().mode {
        Mode::Points { file, out } => {
            let points = read_reference_points(&file)?;
            let fit = fit_homography(&points).with_context(|| file.display().to_string())?;
            info!(
                points = points.len(),
                rms_px = fit.rms_px,
                worst_px = fit.worst_px,
                rms_mm = fit.rms_mm,
                "homography fitted"
            );
            if fit.rms_px > SUSPICIOUS_RMS_PX {
                warn!(
                    "{}: the points disagree with the fit by {:.2} px RMS (worst {:.2} px): \
                     check for a mis-clicked or mis-measured point",
                    file.display(),
                    fit.rms_px,
                    fit.worst_px
                );
            }
            let comment = format!(
                "pushq-calibrate points {}\n{} reference points, residual {:.3} px RMS ({:.4} mm), worst {:.3} px",
                file.display(),
                points.len(),
                fit.rms_px,
                fit.rms_mm,
                fit.worst_px
            );
            write_calibration(&out, &fit.model, &comment)?;
            println!("{}", out.display());
        }
        Mode::Reference {
            input,
            frames,
            out,
            calibration,
            plane_mm,
            allow_objects,
        } => {
            anyhow::ensure!(frames > 0, "--frames: expected at least 1");
            let (calibration, tracker) =
                pushq_tracking::calibration_from_args(calibration, plane_mm)?;
            let s = capture_empty_slide(
                &input,
                frames,
                &out,
                &calibration,
                tracker.unwrap_or_default(),
                allow_objects,
            )?;
            if s.frames < frames {
                warn!(
                    "{input}: ended after {} of {frames} frames; the reference averages those",
                    s.frames
                );
            }
            info!(
                frames = s.frames,
                width = s.width,
                height = s.height,
                "reference frame: grey {:.1}–{:.1}, mean {:.1} ({:.0} % of the brightest at the darkest)",
                s.min,
                s.max,
                s.mean,
                100.0 * s.min / s.max.max(1.0)
            );
            println!("{}", out.display());
        }
        Mode::Sim {
            config,
            width,
            height,
            out,
        } => {
            anyhow::ensure!(
                width > 0 && height > 0,
                "--width/--height: expected positive pixel counts, got {width}x{height}"
            );
            let world = match &config {
                Some(path) => pushq_learning::Config::load(path)?.world,
                None => WorldConfig::default(),
            };
            let model = CameraModel::for_plane(world.width.0, world.height.0, width, height);
            let comment = format!(
                "pushq-calibrate sim: the sim's exact geometry, a {} x {} mm plane in {width} x {height} px frames",
                world.width.0, world.height.0
            );
            write_calibration(&out, &model, &comment)?;
            info!(out = %out.display(), "sim geometry written");
            println!("{}", out.display());
        }
    }
    Ok(())
}

/// Most object positions one refusal lists.
const LISTED_SPOTS: usize = 5;

/// Removes a file when dropped, unless `keep` was called.
struct Scratch<'a>(Option<&'a Path>);

impl Scratch<'_> {
    fn keep(mut self) {
        self.0 = None;
    }
}

impl Drop for Scratch<'_> {
    fn drop(&mut self) {
        if let Some(path) = self.0 {
            let _ = std::fs::remove_file(path);
        }
    }
}

/// Captures the reference beside `out`, looks in the average for what should not be there
/// (balls and the tool, found by the tracker itself against the average's own smoothed
/// background, at the sizes the calibration predicts), and only then renames it onto `out`:
/// a refused capture leaves `out` as it was.
fn capture_empty_slide(
    input: &str,
    frames: u64,
    out: &Path,
    calibration: &pushq_tracking::Calibration,
    config: TrackerConfig,
    allow_objects: bool,
) -> anyhow::Result<pushq_tracking::ReferenceSummary> {
    let name = out
        .file_name()
        .with_context(|| format!("--out {}: expected a file name", out.display()))?;
    let aside = out.with_file_name(format!(
        ".{}.{}.checking.png",
        name.to_string_lossy(),
        std::process::id()
    ));
    let scratch = Scratch(Some(&aside));
    let summary = pushq_tracking::capture_reference(input, frames, &aside)?;
    let reference = pushq_tracking::load_reference(&aside)?;
    let (w, h) = reference.size();
    let mut average = Vec::with_capacity(w * h);
    for j in 0..h {
        average.extend((0..w).map(|i| reference.level(i, j).round().clamp(0.0, 255.0) as u8));
    }
    let mut tracker = Tracker::new(config, calibration.model(w, h));
    let seen = tracker
        .track(&average, w, h, w)
        .with_context(|| format!("{input}: looking for objects in the average"))?;
    if let Some(spots) = objects_seen(seen) {
        if !allow_objects {
            anyhow::bail!(
                "{input}: {spots} in {}, expected an empty slide; clear the slide and move \
                 the tool out of view, or pass --allow-objects ({} not written)",
                averaged(summary.frames),
                out.display()
            );
        }
        warn!(
            "{input}: {spots} in {}; writing it anyway (--allow-objects)",
            averaged(summary.frames)
        );
    }
    std::fs::rename(&aside, out).with_context(|| format!("{}: cannot write", out.display()))?;
    scratch.keep();
    Ok(summary)
}

/// "the frame" or "the average of N frames".
fn averaged(frames: u64) -> String {
    if frames == 1 {
        "the frame".into()
    } else {
        format!("the average of {frames} frames")
    }
}

/// What the tracker found, as "2 ball-sized bright spots at (x, y), (x, y) px and a tool-sized
/// dark spot at (x, y) px"; `None` when it found nothing.
fn objects_seen(result: &TrackResult) -> Option<String> {
    let at = |p: nalgebra::Point2<f64>| format!("({:.0}, {:.0})", p.x, p.y);
    let mut parts = Vec::new();
    if !result.balls.is_empty() {
        let n = result.balls.len();
        let mut list: Vec<String> = result
            .balls
            .iter()
            .take(LISTED_SPOTS)
            .map(|b| at(b.px))
            .collect();
        if n > LISTED_SPOTS {
            list.push("…".into());
        }
        parts.push(format!(
            "{n} ball-sized bright spot{} at {} px",
            if n == 1 { "" } else { "s" },
            list.join(", ")
        ));
    }
    if let Some(tool) = &result.tool {
        parts.push(format!("a tool-sized dark spot at {} px", at(tool.px)));
    }
    (!parts.is_empty()).then(|| parts.join(" and "))
}
