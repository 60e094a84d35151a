//! The tracker as a pipeline stage (the library under `pushq-tracker`): calibration
//! loading, conversion of a `pushq_vision::TrackResult` into a `TrackedState`, the live
//! frame loop over iceoryx2, and the offline mode (a video or image sequence to a CSV).

mod frames;
mod reference;

use std::path::{Path, PathBuf};
use std::time::Duration;

use frames::{Frames, Next, Skip};
pub use reference::{EmptySlideCheck, ReferenceSummary, capture_reference, load_reference};

use pushq_camera::CameraModel;
use pushq_messages::{
    Domain, FrameHeader, FrameReceiver, MAX_BALLS, PixelFormat, StateSender, TrackedBall,
    TrackedPoint, TrackedState, monotonic_ns, waitset,
};
use pushq_vision::{TrackResult, Tracker, TrackerConfig};
use serde::Deserialize;
use tracing::{debug, info, warn};

/// Why the tracker could not start or go on. Each message is one line naming the file,
/// source or service at fault; an I/O cause is the `source()`, not repeated in the
/// message, so a `{:#}` chain prints it once.
#[derive(Debug, thiserror::Error)]
pub enum TrackingError {
    #[error("{path}: cannot read")]
    Read {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("{path}: cannot write")]
    Write {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("{path}:{line}: {message} (in `{text}`)")]
    CalibrationFile {
        path: PathBuf,
        line: usize,
        message: String,
        text: String,
    },
    #[error("--input {0}: expected a video file or an image-sequence pattern")]
    LiveInput(String),
    #[error("reference frame {path}: {message}")]
    Reference { path: PathBuf, message: String },
    /// An empty-slide capture in which the tracker saw a ball or the tool.
    #[error(
        "{input}: {spots}, expected an empty slide; clear the slide and move the tool out of \
         view, or pass --allow-objects ({} not written)",
        out.display()
    )]
    NotEmpty {
        input: String,
        spots: String,
        out: PathBuf,
    },
    /// A frame or gap that `--strict` makes fatal; the text names the file.
    #[error("{0}")]
    BadFrame(String),
    /// An image sequence in which no frame size is more than half of the frames.
    #[error(
        "{input}: no frame size is most of the frames ({sizes}, of {known} read); expected \
         more than half of one size: give each size its own folder or pattern"
    )]
    MixedSizes {
        input: String,
        sizes: String,
        known: usize,
    },
    #[error(transparent)]
    Domain(#[from] pushq_messages::DomainError),
    #[error(transparent)]
    Messages(#[from] pushq_messages::MessagesError),
    #[error(transparent)]
    Source(#[from] pushq_video::SourceError),
}

/// Where pixels are on the plane.
#[derive(Clone, Debug, PartialEq)]
pub enum Calibration {
    /// A measured `[camera]` table.
    Camera(CameraModel),
    /// The sim's geometry: a plane of this many millimetres fitted exactly into each frame.
    Plane { width_mm: f64, height_mm: f64 },
}

impl Calibration {
    /// The sim's default world fitted into each frame: what a sim run without a
    /// calibration file shows.
    pub fn default_plane() -> Calibration {
        let world = pushq_world::WorldConfig::default();
        Calibration::Plane {
            width_mm: world.width.0,
            height_mm: world.height.0,
        }
    }

    /// The model for frames of `width × height` pixels.
    pub fn model(&self, width: usize, height: usize) -> CameraModel {
        match self {
            Calibration::Camera(m) => *m,
            Calibration::Plane {
                width_mm,
                height_mm,
            } => CameraModel::for_plane(*width_mm, *height_mm, width, height),
        }
    }
}

/// Parses `--plane-mm WIDTHxHEIGHT` (millimetres).
pub fn parse_plane(text: &str) -> Result<(f64, f64), String> {
    let bad = || {
        format!("--plane-mm: expected WIDTHxHEIGHT in millimetres, e.g. 141.34x106.0, got {text:?}")
    };
    let (w, h) = text.split_once(['x', 'X']).ok_or_else(bad)?;
    let (w, h): (f64, f64) = (
        w.trim().parse().map_err(|_| bad())?,
        h.trim().parse().map_err(|_| bad())?,
    );
    if w.is_finite() && h.is_finite() && w > 0.0 && h > 0.0 {
        Ok((w, h))
    } else {
        Err(bad())
    }
}

/// A calibration file: a `[camera]` table and optionally a `[tracker]` table overriding
/// `TrackerConfig` fields. Other tables (an experiment file's) are ignored.
#[derive(Debug, Deserialize)]
struct CalibrationFile {
    camera: CameraModel,
    #[serde(default)]
    tracker: Option<TrackerConfig>,
}

/// Reads `path`: the camera model and, when present, tracker settings.
pub fn load_calibration(
    path: &Path,
) -> Result<(CameraModel, Option<TrackerConfig>), TrackingError> {
    let text = std::fs::read_to_string(path).map_err(|source| TrackingError::Read {
        path: path.to_owned(),
        source,
    })?;
    let file: CalibrationFile = toml::from_str(&text).map_err(|e| {
        // One line: file, line number, the offending line and what was wrong with it.
        let at = e.span().map(|s| s.start).unwrap_or(0).min(text.len());
        let line = text[..at].matches('\n').count() + 1;
        TrackingError::CalibrationFile {
            path: path.to_owned(),
            line,
            message: e.message().to_string(),
            text: text.lines().nth(line - 1).unwrap_or("").trim().to_string(),
        }
    })?;
    Ok((file.camera, file.tracker))
}

/// Loads the reference frame at `path`, if any, and refuses one whose size is not the frames'.
fn reference_for(
    path: Option<&Path>,
    width: u32,
    height: u32,
) -> Result<Option<pushq_vision::Reference>, TrackingError> {
    path.map(|p| sized(p, &load_reference(p)?, width, height))
        .transpose()
}

/// `reference` (read from `path`) if it has the frames' size, else the error naming it.
fn sized(
    path: &Path,
    reference: &pushq_vision::Reference,
    width: u32,
    height: u32,
) -> Result<pushq_vision::Reference, TrackingError> {
    let (rw, rh) = reference.size();
    if (rw, rh) != (width as usize, height as usize) {
        return Err(TrackingError::Reference {
            path: path.to_owned(),
            message: format!(
                "{rw}×{rh}, the frames are {width}×{height}: capture it with the camera that takes them"
            ),
        });
    }
    Ok(reference.clone())
}

/// `result` as the message published for the frame with `header`; `received` is when the
/// tracker got the frame. `tracker_published` is left for the caller to stamp at sending.
/// Balls beyond `MAX_BALLS` are dropped (returns how many).
pub fn to_state(
    result: &TrackResult,
    header: &FrameHeader,
    received: u64,
    state: &mut TrackedState,
) -> usize {
    let mut stamps = header.stamps;
    stamps.tracker_received = received;
    *state = TrackedState::empty(header.seq, stamps);
    // The frame bits share their values with TrackedState's (checked in tests).
    state.flags = result.flags.bits() & (TrackedState::BALLS_MERGED | TrackedState::BALL_LOST);
    if let Some(tool) = result.tool {
        state.set_tool(TrackedPoint {
            px: [tool.px.x, tool.px.y],
            mm: [tool.mm.x, tool.mm.y],
        });
    }
    let mut dropped = 0;
    for b in &result.balls {
        let ball = TrackedBall {
            id: b.id.0,
            flags: b.flags.bits(),
            px: [b.px.x, b.px.y],
            mm: [b.mm.x, b.mm.y],
        };
        if state.push_ball(ball).is_err() {
            dropped += 1;
        }
    }
    dropped
}

/// What the loop needs besides the domain.
#[derive(Clone, Debug)]
pub struct RunOptions {
    pub calibration: Calibration,
    pub tracker: TrackerConfig,
    /// Warn when no frame came for this long.
    pub deadline: Duration,
    /// Stop after this many frames (tests); `None`: until SIGINT / SIGTERM.
    pub frames: Option<u64>,
    /// An empty-slide reference frame to measure against (see [`load_reference`]).
    pub reference: Option<PathBuf>,
    /// Node name (`iox2 node list`).
    pub node_name: String,
}

impl Default for RunOptions {
    fn default() -> RunOptions {
        RunOptions {
            calibration: Calibration::default_plane(),
            tracker: TrackerConfig::default(),
            deadline: Duration::from_secs(1),
            frames: None,
            reference: None,
            node_name: "pushq-tracker".into(),
        }
    }
}

/// Frames tracked and states published by one `run`.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct RunSummary {
    pub frames: u64,
    pub skipped: u64,
}

/// Subscribes to `pushq/frames` in `domain`, tracks every frame in place and publishes a
/// `TrackedState` on `pushq/state`, until SIGINT / SIGTERM or `options.frames`.
pub fn run(domain: &Domain, options: &RunOptions) -> Result<RunSummary, TrackingError> {
    let node = domain.node(&options.node_name)?;
    let frames = FrameReceiver::new(&node)?;
    let states = StateSender::new(&node)?;
    let ws = waitset()?;
    let guard = frames.attach_deadline(&ws, options.deadline)?;
    info!(
        domain = domain.name(),
        "tracker: waiting for frames on pushq/frames"
    );

    // Read at start, so that a missing or bad file fails before any frame.
    let reference = match options.reference.as_deref() {
        Some(p) => Some((p, load_reference(p)?)),
        None => None,
    };
    let mut tracker: Option<(Tracker, u32, u32)> = None;
    let mut summary = RunSummary::default();
    let mut stalled = false;
    let mut on_frame = |summary: &mut RunSummary| -> Result<(), TrackingError> {
        let Some(frame) = frames.latest()? else {
            return Ok(());
        };
        let received = monotonic_ns();
        let h = *frame.header();
        if h.format != PixelFormat::GREY8 {
            warn!(
                seq = h.seq,
                format = h.format.0,
                "frame is not Grey8; skipped"
            );
            summary.skipped += 1;
            return Ok(());
        }
        let (w, hgt) = (h.width, h.height);
        if tracker.as_ref().is_none_or(|t| (t.1, t.2) != (w, hgt)) {
            let model = options.calibration.model(w as usize, hgt as usize);
            info!(
                width = w,
                height = hgt,
                "tracker: frame size {w}×{hgt}, camera model {:?}",
                model.projection()
            );
            let mut t = Tracker::new(options.tracker, model);
            t.set_reference(
                reference
                    .as_ref()
                    .map(|(p, r)| sized(p, r, w, hgt))
                    .transpose()?,
            );
            tracker = Some((t, w, hgt));
        }
        let (t, _, _) = tracker.as_mut().expect("set above");
        // One bad frame must not end the tracker: skip it, say so, keep tracking.
        let result = match t.track(frame.pixels(), w as usize, hgt as usize, h.stride as usize) {
            Ok(result) => result,
            Err(e) => {
                warn!(seq = h.seq, "frame not tracked: {e}");
                summary.skipped += 1;
                return Ok(());
            }
        };
        // The state is written straight into its shared-memory sample, before the
        // `tracker_published` stamp: the hop to the learner is then the transport alone.
        let mut state = states.loan(TrackedState::empty(h.seq, h.stamps))?;
        let dropped = to_state(result, &h, received, &mut state);
        if dropped > 0 {
            warn!(
                seq = h.seq,
                dropped, "more than {MAX_BALLS} balls; extra ones not published"
            );
        }
        drop(frame);
        state.stamps.tracker_published = monotonic_ns();
        let (balls, flags, published) = (
            state.ball_count,
            state.flags,
            state.stamps.tracker_published,
        );
        state.send()?;
        summary.frames += 1;
        debug!(
            seq = h.seq,
            balls,
            flags,
            track_us = (published - received) / 1000,
            "state published"
        );
        Ok(())
    };
    pushq_messages::run(&ws, |id| -> Result<bool, TrackingError> {
        if id.has_event_from(&guard) {
            if stalled {
                info!("tracker: frames are back");
                stalled = false;
            }
            on_frame(&mut summary)?;
            if options.frames.is_some_and(|n| summary.frames >= n) {
                return Ok(false);
            }
        } else if id.has_missed_deadline(&guard) {
            // Consume any stray wake-up so the WaitSet does not spin.
            on_frame(&mut summary)?;
            if !stalled {
                warn!(
                    deadline_ms = options.deadline.as_millis() as u64,
                    "tracker: no frame within the deadline"
                );
                stalled = true;
            }
        }
        Ok(true)
    })?;
    info!(
        frames = summary.frames,
        skipped = summary.skipped,
        "tracker: stopped"
    );
    Ok(summary)
}

/// What the offline mode needs: a video or image sequence in, a positions CSV out.
#[derive(Clone, Debug)]
pub struct OfflineOptions {
    /// A `pushq-capture --source` spec naming a file or image sequence.
    pub input: String,
    pub out: PathBuf,
    pub calibration: Calibration,
    pub tracker: TrackerConfig,
    /// A frame that cannot be used (unreadable, another size) or a gap in a numbered
    /// sequence ends the run with an error instead of a warning.
    pub strict: bool,
    pub reference: Option<PathBuf>,
}

/// The header of the offline CSV: one row per object per frame. `frame` is the frame's
/// seq (a recording's, from its sidecar `frames.csv`, else the 0-based index in the file);
/// `id` is the ball's track identity (as `TrackedBall::id` on `pushq/state`) and empty for
/// the tool; `kind` is `tool` or `ball`.
pub const OFFLINE_HEADER: &str = "frame,id,kind,x_px,y_px,x_mm,y_mm";

/// Frames and rows of one offline run.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct OfflineSummary {
    /// Frames tracked (in the CSV).
    pub frames: u64,
    pub rows: u64,
    /// Frames not in the CSV, for any reason (`other_size` of them for their size).
    pub skipped: u64,
    /// Frames skipped because they are not the sequence's frame size.
    pub other_size: u64,
    pub mean_track_ns: u64,
}

/// Opens a recorded input (a file, pattern or sequence, never a live camera) and the
/// camera model its frame size gives: what the offline modes start from.
fn open_recorded(
    input: &str,
    calibration: &Calibration,
    strict: bool,
) -> Result<(pushq_video::SourceSpec, Frames, CameraModel), TrackingError> {
    let spec = pushq_video::SourceSpec::parse(input);
    if spec.is_live() {
        return Err(TrackingError::LiveInput(spec.to_string()));
    }
    let frames = Frames::open(&spec, strict)?;
    let (w, h) = frames.size();
    let model = calibration.model(w as usize, h as usize);
    Ok((spec, frames, model))
}

/// Runs the live tracker's code over every frame of `options.input` and writes
/// [`OFFLINE_HEADER`] rows to `options.out` (written aside and renamed when complete, so a
/// failed run leaves no file).
pub fn offline(options: &OfflineOptions) -> Result<OfflineSummary, TrackingError> {
    use std::io::Write as _;
    let (spec, mut source, model) =
        open_recorded(&options.input, &options.calibration, options.strict)?;
    let (w, h) = source.size();
    info!(
        source = %spec,
        width = w,
        height = h,
        sidecar = source.has_sidecar(),
        "offline tracking"
    );
    let mut tracker = Tracker::new(options.tracker, model);
    tracker.set_reference(reference_for(options.reference.as_deref(), w, h)?);
    let mut pixels = vec![0u8; w as usize * h as usize];
    let mut name = options.out.file_name().unwrap_or_default().to_os_string();
    name.push(".partial");
    let partial = options.out.with_file_name(name);
    let file = std::fs::File::create(&partial).map_err(|source| TrackingError::Write {
        path: partial.clone(),
        source,
    })?;
    let mut csv = std::io::BufWriter::new(file);
    let mut summary = OfflineSummary::default();
    let mut track_ns = 0u64;
    let io = |source: std::io::Error| TrackingError::Write {
        path: partial.clone(),
        source,
    };
    let result = (|| -> Result<(), TrackingError> {
        writeln!(csv, "{OFFLINE_HEADER}").map_err(io)?;
        while let Some(next) = source.next_into(&mut pixels, options.strict)? {
            let seq = match next {
                Next::Frame { seq } => seq,
                Next::Skipped(why) => {
                    summary.skipped += 1;
                    summary.other_size += u64::from(why == Skip::OtherSize);
                    continue;
                }
            };
            let t0 = monotonic_ns();
            let result = match tracker.track(&pixels, w as usize, h as usize, w as usize) {
                Ok(r) => r,
                Err(e) => {
                    warn!(frame = seq, "frame not tracked: {e}");
                    summary.skipped += 1;
                    continue;
                }
            };
            track_ns += monotonic_ns() - t0;
            if let Some(t) = result.tool {
                writeln!(
                    csv,
                    "{},,tool,{},{},{},{}",
                    seq, t.px.x, t.px.y, t.mm.x, t.mm.y
                )
                .map_err(io)?;
                summary.rows += 1;
            }
            for b in &result.balls {
                writeln!(
                    csv,
                    "{},{},ball,{},{},{},{}",
                    seq, b.id.0, b.px.x, b.px.y, b.mm.x, b.mm.y
                )
                .map_err(io)?;
                summary.rows += 1;
            }
            summary.frames += 1;
            debug!(frame = seq, balls = result.balls.len(), "frame tracked");
        }
        csv.flush().map_err(io)?;
        Ok(())
    })();
    drop(csv);
    match result {
        Ok(()) => std::fs::rename(&partial, &options.out).map_err(|source| {
            let _ = std::fs::remove_file(&partial);
            TrackingError::Write {
                path: options.out.clone(),
                source,
            }
        })?,
        Err(e) => {
            let _ = std::fs::remove_file(&partial);
            return Err(e);
        }
    }
    summary.mean_track_ns = track_ns.checked_div(summary.frames).unwrap_or(0);
    info!(
        frames = summary.frames,
        rows = summary.rows,
        skipped = summary.skipped,
        other_size = summary.other_size,
        mean_track_us = summary.mean_track_ns / 1000,
        out = %options.out.display(),
        "offline tracking done"
    );
    if summary.skipped > 0 {
        warn!(
            "{}: {} of {} frames not tracked ({} not {w}×{h}, {} unreadable or untrackable)",
            options.out.display(),
            summary.skipped,
            summary.frames + summary.skipped,
            summary.other_size,
            summary.skipped - summary.other_size
        );
    }
    Ok(summary)
}

/// What `pushq-tracker check` needs: a few frames of a file or image sequence.
#[derive(Clone, Debug)]
pub struct CheckOptions {
    pub input: String,
    pub frames: u64,
    pub calibration: Calibration,
    pub tracker: TrackerConfig,
    pub reference: Option<PathBuf>,
}

/// What the tracker saw in the frames `check` read, with advice where detection is marginal.
#[derive(Clone, Debug, Default)]
pub struct CheckReport {
    pub frames: u64,
    pub width: u32,
    pub height: u32,
    /// One line per finding, most useful first.
    pub lines: Vec<String>,
    /// Settings to change (empty: detection has margin everywhere).
    pub advice: Vec<String>,
}

impl std::fmt::Display for CheckReport {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        writeln!(
            f,
            "{} frames of {}×{} checked",
            self.frames, self.width, self.height
        )?;
        for l in &self.lines {
            writeln!(f, "  {l}")?;
        }
        if self.advice.is_empty() {
            writeln!(f, "detection has margin: nothing to change")?;
        } else {
            for a in &self.advice {
                writeln!(f, "advice: {a}")?;
            }
        }
        Ok(())
    }
}

/// Tracks the first `options.frames` frames of `options.input` and reports, per the tracker's
/// diagnostics, the background level and spread, the contrast of tool and balls, the
/// candidates by size, and which setting to change when detection is marginal.
pub fn check(options: &CheckOptions) -> Result<CheckReport, TrackingError> {
    let (_, mut source, model) = open_recorded(&options.input, &options.calibration, false)?;
    let (w, h) = source.size();
    let cfg = options.tracker;
    let mut tracker = Tracker::new(cfg, model);
    tracker.set_reference(reference_for(options.reference.as_deref(), w, h)?);
    let mut pixels = vec![0u8; w as usize * h as usize];
    let mut report = CheckReport {
        width: w,
        height: h,
        ..CheckReport::default()
    };
    let (mut tools, mut balls, mut merged) = (0u64, 0usize, 0usize);
    let mut diags = Vec::new();
    while report.frames < options.frames.max(1) {
        match source.next_into(&mut pixels, false)? {
            None => break,
            Some(Next::Skipped(_)) => continue,
            Some(Next::Frame { .. }) => {}
        }
        let result = match tracker.track(&pixels, w as usize, h as usize, w as usize) {
            Ok(r) => r,
            Err(e) => {
                warn!(frame = report.frames, "frame not tracked: {e}");
                continue;
            }
        };
        tools += u64::from(result.tool.is_some());
        balls += result.balls.len();
        merged += result
            .balls
            .iter()
            .filter(|b| b.flags.contains(pushq_vision::Flags::BALLS_MERGED))
            .count();
        diags.push(*tracker.diagnostics());
        report.frames += 1;
    }
    let n = diags.len().max(1) as f64;
    let mean = |f: &dyn Fn(&pushq_vision::Diagnostics) -> f64| diags.iter().map(f).sum::<f64>() / n;
    let bg = mean(&|d| d.background);
    let (lo, hi) = (
        mean(&|d| d.background_range.0),
        mean(&|d| d.background_range.1),
    );
    let sigma = mean(&|d| d.noise_sigma);
    let ball_thr = mean(&|d| d.ball_threshold);
    let tool_thr = mean(&|d| d.tool_threshold);
    let ball_c: Vec<f64> = diags.iter().filter_map(|d| d.ball_contrast).collect();
    let tool_c: Vec<f64> = diags.iter().filter_map(|d| d.tool_contrast).collect();
    let avg = |v: &[f64]| (!v.is_empty()).then(|| v.iter().sum::<f64>() / v.len() as f64);
    let centre = nalgebra::Point2::new((f64::from(w) - 1.0) / 2.0, (f64::from(h) - 1.0) / 2.0);
    let mm_per_px = model.mm_per_px_at(model.pixel_to_plane(centre));
    let ball_px = cfg.ball_radius.get() / mm_per_px.x;
    let tool_px = cfg.tool_radius.get() / mm_per_px.x;
    let lines = &mut report.lines;
    let advice = &mut report.advice;
    lines.push(format!(
        "calibration: {:.4} mm/px at the centre: ball radius {ball_px:.1} px, tool radius {tool_px:.1} px",
        mm_per_px.x
    ));
    lines.push(format!(
        "background: {bg:.0} grey typical, {lo:.0}–{hi:.0} over the frame ({:.0} % of the brightest at the darkest), noise σ {sigma:.1} grey ({:.1} %)",
        100.0 * lo / hi.max(1.0),
        100.0 * sigma / bg.max(1.0)
    ));
    lines.push(format!(
        "thresholds: balls +{:.0} %, tool −{:.0} % of the background (settings {:.0} % / {:.0} %, or {} noise σ)",
        100.0 * ball_thr,
        100.0 * tool_thr,
        100.0 * cfg.ball_contrast,
        100.0 * cfg.tool_contrast,
        cfg.noise_sigmas
    ));
    match avg(&ball_c) {
        Some(c) => lines.push(format!(
            "ball contrast: +{:.0} % (lone balls' mean)",
            100.0 * c
        )),
        None => lines.push("ball contrast: no lone ball of the expected size seen".into()),
    }
    match avg(&tool_c) {
        Some(c) => lines.push(format!("tool contrast: {:.0} %", 100.0 * c)),
        None => lines.push("tool contrast: no tool seen".into()),
    }
    let sum = |f: &dyn Fn(&pushq_vision::Diagnostics) -> usize| diags.iter().map(f).sum::<usize>();
    lines.push(format!(
        "candidates per frame: light {:.1} (too small {:.1}, larger than one ball {:.1}), dark {:.1} (of the tool's size {:.1})",
        sum(&|d| d.light_candidates) as f64 / n,
        sum(&|d| d.small_candidates) as f64 / n,
        sum(&|d| d.merged_candidates) as f64 / n,
        sum(&|d| d.dark_candidates) as f64 / n,
        sum(&|d| d.tool_candidates) as f64 / n,
    ));
    lines.push(format!(
        "found: tool in {tools} of {} frames, {:.1} balls per frame ({:.1} in merged blobs)",
        report.frames,
        balls as f64 / n,
        merged as f64 / n
    ));

    if lo < 0.5 * hi {
        advice.push(format!(
            "the light falls to {:.0} % of its peak: even out the illumination (the tracker corrects it, but contrast over noise suffers where it is dark)",
            100.0 * lo / hi.max(1.0)
        ));
    }
    if ball_thr > cfg.ball_contrast + 1e-9 {
        advice.push(format!(
            "noise (σ {sigma:.1} grey) sets the ball threshold above `ball_contrast`: more light or less gain would lower it"
        ));
    }
    match avg(&ball_c) {
        Some(c) if c < 2.0 * ball_thr => advice.push(format!(
            "balls are only +{:.0} % above the background, under twice the threshold: set `ball_contrast = {:.2}` in the [tracker] table, or raise the balls' contrast (lighting)",
            100.0 * c,
            (c / 2.0).max(0.02)
        )),
        Some(c) if bg * (1.0 + c) >= 250.0 => advice.push(
            "balls reach saturation (255): lower the exposure or gain".to_string(),
        ),
        Some(_) => {}
        None => advice.push(format!(
            "no lone ball of {ball_px:.1} px radius found: check the calibration (mm/px) and `ball_radius`, or lower `ball_contrast`"
        )),
    }
    match avg(&tool_c) {
        Some(c) if -c < 2.0 * tool_thr => advice.push(format!(
            "the tool is only {:.0} % darker than the background, under twice the threshold: set `tool_contrast = {:.2}`",
            -100.0 * c,
            (-c / 2.0).max(0.02)
        )),
        Some(_) => {}
        None if sum(&|d| d.dark_candidates) > 0 => advice.push(format!(
            "dark blobs were found but none of the tool's size ({tool_px:.1} px radius): check the calibration and `tool_radius`"
        )),
        None => advice.push(format!(
            "no dark blob at all: the tool is less than {:.0} % darker than the background; lower `tool_contrast`",
            100.0 * tool_thr
        )),
    }
    if tools < report.frames && tools > 0 {
        advice.push(format!(
            "the tool was missed in {} of {} frames",
            report.frames - tools,
            report.frames
        ));
    }
    Ok(report)
}

/// For `main`: the default calibration file path is none; kept here so `main` stays thin.
pub fn calibration_from_args(
    file: Option<PathBuf>,
    plane: Option<(f64, f64)>,
) -> Result<(Calibration, Option<TrackerConfig>), TrackingError> {
    match (file, plane) {
        (Some(path), _) => {
            let (model, tracker) = load_calibration(&path)?;
            Ok((Calibration::Camera(model), tracker))
        }
        (None, Some((width_mm, height_mm))) => Ok((
            Calibration::Plane {
                width_mm,
                height_mm,
            },
            None,
        )),
        (None, None) => Ok((Calibration::default_plane(), None)),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use pushq_vision::Flags;

    #[test]
    fn frame_flag_bits_match_the_message() {
        assert_eq!(Flags::TOOL_FOUND.bits(), TrackedState::TOOL_FOUND);
        assert_eq!(Flags::BALLS_MERGED.bits(), TrackedState::BALLS_MERGED);
        assert_eq!(Flags::BALL_LOST.bits(), TrackedState::BALL_LOST);
    }

    #[test]
    fn plane_argument() {
        assert_eq!(parse_plane("141.34x106.0"), Ok((141.34, 106.0)));
        assert!(parse_plane("141.34").is_err());
        assert!(parse_plane("-1x2").is_err());
    }

    #[test]
    fn calibration_file_with_and_without_tracker_table() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("cal.toml");
        std::fs::write(
            &p,
            "[camera]\nmm_per_px = 0.2\n\n[tracker]\nball_contrast = 0.3\n",
        )
        .unwrap();
        let (m, t) = load_calibration(&p).unwrap();
        assert_eq!(
            m.pixel_to_plane(nalgebra::Point2::new(0.0, 0.0)),
            nalgebra::Point2::new(0.1, 0.1)
        );
        assert_eq!(t.unwrap().ball_contrast, 0.3);
        std::fs::write(&p, "[camera]\nhomography = [[1.0, 0.0], [0.0, 1.0]]\n").unwrap();
        let err = load_calibration(&p).unwrap_err().to_string();
        assert!(
            err.contains("cal.toml") && err.contains("homography"),
            "{err}"
        );

        // What failed in the message, why in the source: a `{:#}` chain prints it once.
        let missing = p.with_file_name("missing.toml");
        let err = load_calibration(&missing).unwrap_err();
        assert_eq!(
            err.to_string(),
            format!("{}: cannot read", missing.display())
        );
        let source = std::error::Error::source(&err).expect("the I/O error as source");
        assert!(source.to_string().contains("No such file"), "{source}");
    }
}
