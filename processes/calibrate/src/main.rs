//! `pushq-calibrate`: writes the `[camera]` table the tracker reads with `--calibration`,
//! either fitted to reference points clicked in a camera image or the sim's exact geometry.

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::Context;
use clap::{Parser, Subcommand};
use pushq_camera::{CameraModel, fit_homography, read_reference_points, write_calibration};
use pushq_process::values;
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
        #[arg(long, value_name = "N", default_value_t = 32, allow_negative_numbers = true,
              value_parser = values::count(1u64, 100_000, "frames"))]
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
        #[arg(long, default_value_t = 768, allow_negative_numbers = true,
              value_parser = values::count(1usize, 16_384, "pixels"))]
        width: usize,
        /// Frame height in pixels (as `pushq-sim --height`).
        #[arg(long, default_value_t = 576, allow_negative_numbers = true,
              value_parser = values::count(1usize, 16_384, "pixels"))]
        height: usize,
        #[arg(long, default_value = "runs/calibration.toml")]
        out: PathBuf,
    },
}

fn main() -> ExitCode {
    pushq_process::run("pushq-calibrate", real_main)
}

fn real_main() -> anyhow::Result<()> {
    match values::parse_args::<Args>().mode {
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
            let check = pushq_tracking::EmptySlideCheck {
                calibration,
                tracker: tracker.unwrap_or_default(),
                allow_objects,
            };
            let s = pushq_tracking::capture_reference(&input, frames, &out, &check)?;
            if let Some(objects) = &s.objects {
                warn!("{input}: {objects}; writing it anyway (--allow-objects)");
            }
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
