//! `pushq-calibrate`: writes the `[camera]` table the tracker reads with `--calibration`,
//! either fitted to reference points clicked in a camera image or the sim's exact geometry;
//! and (`world`) the `[world]` table fitted to a recording by [`pushq_identify`].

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
    /// Fits the world to a pushq-record recording of random or greedy motion (a few
    /// minutes): the step, dead zone and `[world.rig]` (gain, backlash, breakaway, lag,
    /// overshoot, ball slide) with the camera latency, replaying the stage's GRBL motion
    /// between the reports' stamps; prints each with its uncertainty and writes a
    /// `[world]` config for `pushq-learner train --config`. A recording without stamps
    /// (before pushq-record wrote them) gets the step per axis and the dead zone only.
    World {
        /// The recording's folder (frames.csv, commands.csv).
        #[arg(long, value_name = "DIR")]
        recording: PathBuf,
        /// Experiment TOML whose `[world]` gives what is not fitted (plane, tool and ball
        /// sizes, balls) [default: the default world].
        #[arg(long, value_name = "FILE")]
        config: Option<PathBuf>,
        /// Where to write the fitted world.
        #[arg(long, value_name = "FILE", default_value = "runs/world.toml")]
        out: PathBuf,
        /// The camera's frame rate during the recording (for the delay in ms).
        #[arg(long, default_value_t = 25.0, allow_negative_numbers = true,
              value_parser = values::rate(0.01, 10_000.0))]
        fps: f64,
        /// Bootstrap resamples for the uncertainties.
        #[arg(long, value_name = "N", default_value_t = 40, allow_negative_numbers = true,
              value_parser = values::count(2usize, 10_000, "resamples"))]
        bootstrap: usize,
        /// Use only the recording's first S seconds (at `--fps`): how much would have done.
        #[arg(long, value_name = "S", allow_negative_numbers = true,
              value_parser = values::seconds(1.0, 1e7))]
        first_s: Option<f64>,
        /// Fit to the sim's true tool positions instead of the tracked ones (a sim
        /// recording only: tells the fit's error from the tracker's).
        #[arg(long)]
        truth: bool,
        /// The stage's jog feed during the recording, mm/min (as pushq-sim --stage-feed;
        /// pushq-motor logs the feed it jogs at).
        #[arg(long, value_name = "MM_PER_MIN", default_value_t = 4673.0, allow_negative_numbers = true,
              value_parser = values::number(1.0, 100_000.0, "mm/min"))]
        stage_feed: f64,
        /// A GRBL setting of the stage, e.g. `--stage-set 120=1500` (repeatable), over
        /// docs/hardware.md's recommended ones (as pushq-sim --stage-set; `$$` prints a rig's).
        #[arg(long, value_name = "N=V")]
        stage_set: Vec<String>,
    },
}

fn main() -> ExitCode {
    let bad_recording = std::cell::Cell::new(false);
    let code = pushq_process::run("pushq-calibrate", || {
        let r = real_main();
        if let Err(e) = &r {
            bad_recording.set(e.downcast_ref::<pushq_identify::RecordingError>().is_some());
        }
        r
    });
    // A recording that is not one is bad input, as a bad flag is (clap's exit 2).
    if bad_recording.get() {
        ExitCode::from(2)
    } else {
        code
    }
}

/// `pushq-calibrate world`: the fit, its lines on stdout, the config written.
fn world(
    recording: &std::path::Path,
    config: Option<&std::path::Path>,
    out: &std::path::Path,
    first_frames: Option<u64>,
    opts: pushq_identify::FitOptions,
) -> anyhow::Result<()> {
    let base = match config {
        Some(path) => pushq_learning::Config::load(path)?.world,
        None => WorldConfig::default(),
    };
    let mut rec = pushq_identify::Recording::load(recording)?;
    if let Some(n) = first_frames {
        rec = rec.first(n);
    }
    let id = pushq_identify::identify(
        &rec,
        &pushq_identify::FitOptions { base, ..opts },
        recording,
    )?;
    // The config first: a closed stdout (`| head`) must not lose it.
    if let Some(dir) = out.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).with_context(|| dir.display().to_string())?;
    }
    std::fs::write(out, id.to_toml(&recording.display().to_string()))
        .with_context(|| out.display().to_string())?;
    let mut text = String::new();
    for e in &id.estimates {
        text.push_str(&format!("{e}\n"));
    }
    for n in &id.notes {
        text.push_str(&format!("{n}\n"));
    }
    text.push_str(&format!(
        "{} executed steps, replay residual {:.3} mm RMS\n{}\n",
        id.steps,
        id.rms_mm,
        out.display()
    ));
    std::io::Write::write_all(&mut std::io::stdout().lock(), text.as_bytes()).context("stdout")?;
    Ok(())
}

/// The stage of `--stage-feed` and `--stage-set`: GRBL at the recommended settings with
/// the given ones changed, checked as GRBL 1.1h checks `$N=V`.
fn stage_profile(feed_mm_min: f64, set: &[String]) -> anyhow::Result<pushq_identify::StageProfile> {
    let settings = pushq_simulation::StageModel::recommended_settings_with(set)?;
    Ok(pushq_identify::StageProfile {
        settings,
        feed_mm_min,
    })
}

fn real_main() -> anyhow::Result<()> {
    match values::parse_args::<Args>().mode {
        Mode::World {
            recording,
            config,
            out,
            fps,
            bootstrap,
            truth,
            first_s,
            stage_feed,
            stage_set,
        } => world(
            &recording,
            config.as_deref(),
            &out,
            first_s.map(|s| (s * fps).round() as u64),
            pushq_identify::FitOptions {
                fps,
                bootstrap,
                truth,
                stage: Some(stage_profile(stage_feed, &stage_set)?),
                ..pushq_identify::FitOptions::default()
            },
        )?,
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
